"""`vtt experiment`: spec validation, the grid's commands, the table and figure, and a real
tiny grid that skips its finished run when started again."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from services.experiment.report import (
    collect,
    figure_baseline,
    mark_steps,
    mean_curve,
    mean_success,
    report,
    steps_to,
    success_at,
)
from services.experiment.spec import SpecError, load_spec, parse_spec, plan

REPO = Path(__file__).resolve().parents[3]


def _spec(**over) -> dict:
    data = {"tasks": ["reach"], "fusions": ["vtt"], "seeds": [0, 1],
            "budget": {"minutes": 1}, "name": "t"}
    for key, value in over.items():
        if value is None:
            data.pop(key, None)
        else:
            data[key] = value
    return data


@pytest.mark.parametrize("data, match", [
    (_spec(colour="red"), "unknown key 'colour'"),
    (_spec(budget={"minutes": 1, "minute": 2}), "'budget.minute'"),
    (_spec(budget={"final_eval_episodes": 5}), "budget.minutes"),
    (_spec(budget={"minutes": "30"}), r"budget.minutes must be a number, got '30' \(str\)"),
    (_spec(budget={"minutes": True}), "budget.minutes must be a number"),
    (_spec(budget={"minutes": 0}), "budget.minutes must be >="),
    (_spec(budget={"minutes": 1, "final_eval_episodes": 2.5}), "final_eval_episodes must be an"),
    (_spec(budget={"minutes": 1, "args": ["--task", "pushing"]}), "--task is set by the runner"),
    (_spec(budget={"minutes": 1, "args": ["--min-step", "5"]}), "vtt local refuses"),
    (_spec(budget={"minutes": 1, "args": "--pretrain 5"}), "budget.args must be a list"),
    (_spec(budget={"minutes": 1, "set": ["sac.batch_size"]}), "budget.set"),
    (_spec(budget={"minutes": 1, "steps": 2000}), "exactly one of 'budget.steps'"),
    (_spec(budget={"steps": 50}), "budget.steps must be >= 100"),
    (_spec(budget={"steps": 2000.5}), "budget.steps must be an integer"),
    (_spec(budget={"steps": 2000, "marks": 0}), "budget.marks must be >= 1"),
    (_spec(budget={"steps": 2000, "args": ["--steps", "5"]}), "--steps is set by the runner"),
    (_spec(seeds=["0"]), "seeds must hold ints"),
    (_spec(seeds=[]), "seeds must be a non-empty list"),
    (_spec(seeds=[1, 1]), "seeds repeats"),
    (_spec(tasks=["reaching"]), "tasks: unknown value 'reaching'"),
    (_spec(fusions=["transformer"]), "fusions: unknown value"),
    (_spec(fusions=None), "missing key 'fusions'"),
    (_spec(preset="gpu"), "preset: unknown value"),
    (_spec(ablations={"a": {"contact": False}}), "'ablations.a.contact'"),
    (_spec(ablations={"a": {"contact_loss": "no"}}), "ablations.a.contact_loss must be true"),
    (_spec(ablations={"a": {"compression": 0}}), "ablations.a.compression must be >= 1"),
    (_spec(ablations={"a": 3}), "ablations.a must be a table"),
    (_spec(ablations={"a": {"args": "--demos x"}}), "ablations.a.args must be a list"),
    (_spec(ablations={"a": {"args": ["--seed", "3"]}}), "ablations.a.args: --seed is set by"),
    (_spec(ablations={"a": {"args": ["--set", "x=1"]}}), "in ablations.a.set, not --set"),
    (_spec(ablations={"a": {"args": ["--demo-ratios", "1"]}}),
     "ablations.a.args: vtt local refuses"),
])
def test_bad_specs_are_refused_naming_the_key(data, match):
    with pytest.raises(SpecError, match=match):
        parse_spec(data)


def test_spec_file_errors_name_the_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("tasks = [reach]\n")
    with pytest.raises(SpecError, match="bad.toml: not valid TOML"):
        load_spec(bad)
    bad.write_text('tasks = ["reach"]\nfusions = ["vtt"]\nseeds = [0]\n[budget]\nminutes = 1\n'
                   'episodes = 3\n')
    with pytest.raises(SpecError, match=r"bad.toml: unknown key 'budget.episodes'"):
        load_spec(bad)
    with pytest.raises(SpecError, match="no spec file"):
        load_spec(tmp_path / "none.toml")
    proc = subprocess.run([sys.executable, "-m", "services.cli", "experiment", str(bad)],
                          capture_output=True, text=True, cwd=REPO, timeout=60)
    assert proc.returncode != 0 and "budget.episodes" in proc.stderr


def test_the_shipped_specs_plan_their_grids():
    reach = load_spec(REPO / "experiments" / "reach_vtt.toml")
    runs = plan(reach)
    assert [(r.task, r.fusion, r.seed) for r in runs] == [("reach", "vtt", 0), ("reach", "vtt", 1)]
    assert reach.minutes == 30 and all("--minutes" in r.argv for r in runs)
    push = load_spec(REPO / "experiments" / "pushing_vtt_concat.toml")
    runs = plan(push)
    assert sorted((r.fusion, r.seed) for r in runs) == [("concat", 0), ("concat", 1),
                                                        ("vtt", 0), ("vtt", 1)]
    # one seed's fusions come together: with --jobs 2 they run side by side
    assert [(r.fusion, r.seed) for r in runs[:2]] == [("vtt", 0), ("concat", 0)]
    assert push.minutes == 150 and {r.task for r in runs} == {"pushing"}
    assert len({r.folder for r in runs}) == 4


def test_every_shipped_spec_parses_and_a_step_budget_names_all_its_pacing_or_none():
    specs = sorted((REPO / "experiments").glob("*.toml"))
    assert len(specs) >= 3
    for path in specs:
        spec = load_spec(path)
        assert plan(spec), path.name
        # a step budget takes the learning recipe's pacing unless the spec names its own,
        # and then all of it: half a pacing would mix the recipe with another
        pacing = {"--updates-per-step", "--min-steps", "--pretrain"}
        assert spec.steps is None or pacing & set(spec.args) in (set(), pacing), path.name
    pilot = load_spec(REPO / "experiments" / "pilot_dense.toml")
    assert pilot.steps == 6000 and set(pilot.tasks) == {"door", "picking", "peg_insertion"}


def test_ablation_switches_map_onto_config_overrides(tmp_path):
    from services.builder import agent_config
    from vtt.models import encoder_parameters

    spec = parse_spec(_spec(
        fusions=["vtt", "concat"], seeds=[3], out=str(tmp_path),
        budget={"minutes": 1, "set": ["sac.batch_size=16"]},
        ablations={"full": {}, "no_contact": {"contact_loss": False},
                   "no_align": {"alignment_loss": False}, "flat": {"compression": 1},
                   "matched": {"param_matched": True}}))
    runs = {(r.fusion, r.ablation): r for r in plan(spec, jobs=2)}
    assert len(runs) == 10

    def sets(run):
        return [run.argv[i + 1] for i, a in enumerate(run.argv) if a == "--set"]

    assert sets(runs["vtt", "full"]) == ["sac.batch_size=16"]
    assert "contact_loss=false" in sets(runs["concat", "no_contact"])
    assert "alignment_loss=false" in sets(runs["vtt", "no_align"])
    assert "fusion.compression=1" in sets(runs["vtt", "flat"])
    assert not any(s.startswith("fusion.cnn_channels") for s in sets(runs["vtt", "matched"]))
    width = [int(s.split("=")[1]) for s in sets(runs["concat", "matched"])
             if s.startswith("fusion.cnn_channels=")]
    assert len(width) == 1
    vtt = encoder_parameters(agent_config("cpu", "vtt", "reach", device="cpu").fusion)
    default = agent_config("cpu", "concat", "reach", device="cpu").fusion
    matched = agent_config("cpu", "concat", "reach", device="cpu",
                           overrides={"fusion": {"cnn_channels": width[0]}}).fusion
    assert width[0] != default.cnn_channels
    assert abs(encoder_parameters(matched) - vtt) < abs(encoder_parameters(default) - vtt)
    run = runs["concat", "no_contact"]
    assert run.folder == tmp_path / "runs" / "reach-concat-no_contact-s3"
    demo = parse_spec(_spec(budget={"minutes": 1, "args": ["--pretrain", "5"]},
                            ablations={"plain": {}, "demos": {"args": ["--demos", "d"]}}))
    argv = {r.ablation: r.argv for r in plan(demo)}
    assert "--demos" not in argv["plain"]
    assert argv["demos"][argv["demos"].index("--demos") + 1] == "d"
    assert argv["demos"].index("--demos") > argv["demos"].index("--pretrain")  # after budget's
    assert run.argv[run.argv.index("--threads") + 1] == "1"  # jobs > 1: one thread each


def test_steps_to_and_the_mean_curve_over_seeds():
    a = [{"env_steps": 0, "success_rate": 0.0}, {"env_steps": 1000, "success_rate": 0.6},
         {"env_steps": 2000, "success_rate": 0.9}]
    b = [{"env_steps": 10, "success_rate": 0.2}, {"env_steps": 1010, "success_rate": 0.4},
         {"env_steps": 1900, "success_rate": 0.5}]
    assert steps_to(a, 0.5) == 1000 and steps_to(a, 0.8) == 2000
    assert steps_to(b, 0.5) == 1900 and steps_to(b, 0.8) is None
    curve = mean_curve([a, b])
    assert curve["env_steps"] == [10, 1000, 1010, 1900] and curve["seeds"] == 2
    assert curve["mean"][1] == pytest.approx((0.6 + (0.2 + 0.2 * 990 / 1000)) / 2)
    assert curve["std"][0] > 0.0
    one = mean_curve([a])
    assert one["std"] == [0.0, 0.0, 0.0] and one["mean"] == [0.0, 0.6, 0.9]


def test_a_step_budget_gives_every_run_the_same_env_steps():
    spec = parse_spec(_spec(fusions=["vtt", "concat"], budget={"steps": 6000, "marks": 2000}))
    assert spec.steps == 6000 and spec.minutes is None
    for run in plan(spec):
        assert run.argv[run.argv.index("--steps") + 1] == "6000" and "--minutes" not in run.argv
    assert mark_steps(spec, []) == [2000, 4000, 6000]
    odd = parse_spec(_spec(budget={"steps": 5000, "marks": 2000}))
    assert mark_steps(odd, []) == [2000, 4000, 5000]  # the budget itself is a column


def test_success_at_marks_and_the_mean_success_over_the_run():
    rows = [{"env_steps": 1003, "success_rate": 0.0}, {"env_steps": 2004, "success_rate": 0.5},
            {"env_steps": 3001, "success_rate": 1.0}]
    assert success_at(rows, 2004) == 0.5 and success_at(rows, 1000) is None
    assert success_at(rows, 2500) == pytest.approx(0.5 + 0.5 * 496 / 997)
    assert success_at(rows, 3002) is None
    # trapezoids: (0 + 0.5) / 2 over 1001 steps, (0.5 + 1) / 2 over 997, / 1998
    assert mean_success(rows) == pytest.approx((0.25 * 1001 + 0.75 * 997) / 1998)
    assert mean_success(rows[:1]) is None


def _fake_finished(run, success: float, curve: list[tuple[int, float]],
                   found: dict | None = None) -> None:
    """A run folder as vtt local leaves it: final_eval.json, eval.csv and summary.json (with
    `found`, what the training episodes found: the summary's actor_* keys)."""
    from vtt.learning.curves import CurveLog

    log = CurveLog(run.folder)
    for steps, rate in curve:
        log.append({"env_steps": steps, "learner_step": steps // 10, "weights_version": 1,
                    "success_rate": rate, "mean_return": rate * 10, "episodes": 5, "wall_s": 1})
    (run.folder / "final_eval.json").write_text(json.dumps({
        "final_eval_success": success, "random_success": 0.2, "final_eval_return": success * 10,
        "random_return": -3.0, "env_steps": curve[-1][0], "final_eval_episodes": 100,
        "updates": curve[-1][0] // 2, "train_wall_s": 600.0}))
    (run.folder / "summary.json").write_text(json.dumps({
        "iterations": curve[-1][0] // 2, "train_wall_s": 600.0, **(found or {})}))


def test_report_writes_the_table_and_the_figure(tmp_path):
    spec = parse_spec(_spec(fusions=["vtt", "concat"], out=str(tmp_path)))
    runs = {(r.fusion, r.seed): r for r in plan(spec)}
    _fake_finished(runs["vtt", 0], 0.9, [(0, 0.1), (1000, 0.5), (2000, 0.8)],
                   {"actor_episodes": 40, "actor_successes": 7, "actor_touching_share": 0.2})
    _fake_finished(runs["vtt", 1], 0.7, [(0, 0.0), (1000, 0.3), (2000, 0.6)],
                   {"actor_episodes": 38, "actor_successes": 3, "actor_touching_share": 0.4})
    _fake_finished(runs["concat", 0], 0.4, [(0, 0.1), (1000, 0.2), (2000, 0.4)])
    out = report(spec, list(runs.values()))  # concat seed 1 has not finished
    rows = {r["fusion"]: r for r in json.loads(Path(out["table_json"]).read_text())["rows"]}
    assert rows["vtt"]["final_success_mean"] == pytest.approx(0.8)
    assert rows["vtt"]["final_success_std"] == pytest.approx(0.1414, abs=1e-3)  # ddof=1
    assert rows["vtt"]["steps_to_50_per_seed"] == [1000, 2000]
    assert rows["vtt"]["steps_to_50_mean"] == 1500 and rows["vtt"]["steps_to_80_reached"] == 1
    assert rows["concat"]["seeds"] == [0] and rows["concat"]["final_success_std"] == 0.0
    assert rows["concat"]["steps_to_50_mean"] is None
    md = Path(out["table_md"]).read_text()
    assert "| reach | vtt | full | 2/2 | 0.80 ± 0.14 | 0.20 |" in md
    assert "| reach | concat | full | 1/2 | 0.40 ± 0.00 |" in md and "- (0/1)" in md
    assert Path(out["figure"]).read_bytes()[:4] == b"\x89PNG"
    # half the best arm's (vtt, 0.8) final success: 0.4, reached at 1000 / 1000 / 2000
    assert rows["vtt"]["half_best_threshold"] == pytest.approx(0.4)
    assert rows["vtt"]["steps_to_half_best_per_seed"] == [1000, 2000]
    assert rows["concat"]["steps_to_half_best_per_seed"] == [2000]
    assert rows["vtt"]["mean_success_per_seed"] == pytest.approx([0.475, 0.3])
    assert rows["vtt"]["success_at"]["2000"] == {"mean": pytest.approx(0.7),
                                                 "std": pytest.approx(0.1414, abs=1e-3),
                                                 "seeds": 2}
    assert rows["vtt"]["updates_per_s_mean"] == pytest.approx(1000 / 600)
    assert "| reach | vtt | full | 0.70 ± 0.14 | 10 | 1.67 |" in md  # the 2,000 mark
    # what the training episodes found; a run without the keys (concat's) shows "-"
    assert rows["vtt"]["training_successes_per_seed"] == [7, 3]
    assert rows["vtt"]["touching_share_mean"] == pytest.approx(0.3)
    assert "| reach | vtt | full | 7/40, 3/38 | 0.30 ± 0.14 |" in md
    assert "| reach | concat | full | - | - |" in md
    # the figure's dashed line: the random policy on the periodic episodes where known
    (runs["vtt", 0].folder / "baseline.json").write_text(json.dumps({"success_rate": 0.3}))
    results = collect(list(runs.values()))
    assert figure_baseline(results, "reach") == pytest.approx((0.3 + 0.2 + 0.2) / 3)
    assert figure_baseline(results, "pushing") is None


def _tiny_spec(tmp_path, minutes: float):
    """A one-run spec (reach, VTT, seed 0) of the tiny preset, writing under tmp_path/out."""
    spec = tmp_path / "tiny.toml"
    spec.write_text(f"""
name = "tiny"
out = "{tmp_path / 'out'}"
tasks = ["reach"]
fusions = ["vtt"]
seeds = [0]
preset = "tiny"
[budget]
minutes = {minutes}
final_eval_episodes = 2
args = ["--min-steps", "40", "--pretrain", "1", "--eval-every", "40", "--eval-episodes", "1",
        "--threads", "1"]
""")
    return spec


@pytest.mark.slow
def test_vtt_experiment_runs_a_tiny_grid_and_skips_it_when_restarted(tmp_path):
    spec = _tiny_spec(tmp_path, minutes=0.1)
    run_dir = tmp_path / "out" / "runs" / "reach-vtt-full-s0"
    run_dir.mkdir(parents=True)
    (run_dir / "eval.csv").write_text("left by an interrupted run\n")  # unfinished: replaced
    cmd = [sys.executable, "-m", "services.cli", "experiment", str(spec), "--json"]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    first = json.loads(proc.stdout.strip().splitlines()[-1])
    assert first["finished"] == ["reach-vtt-full-s0"] and first["skipped"] == []
    assert "interrupted" not in (run_dir / "eval.csv").read_text()
    final = json.loads((run_dir / "final_eval.json").read_text())
    assert final["final_eval_episodes"] == 2 and "final eval" in (run_dir / "local.log").read_text()
    row = first["rows"][0]
    assert row["seeds"] == [0] and row["final_success_mean"] == final["final_eval_success"]
    assert "| reach | vtt | full | 1/1 |" in Path(first["table_md"]).read_text()
    assert Path(first["figure"]).read_bytes()[:4] == b"\x89PNG"
    stamp = (run_dir / "final_eval.json").stat().st_mtime_ns
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    again = json.loads(proc.stdout.strip().splitlines()[-1])
    assert again["skipped"] == ["reach-vtt-full-s0"] and again["finished"] == []
    assert (run_dir / "final_eval.json").stat().st_mtime_ns == stamp  # not run again
    assert "start  reach-vtt-full-s0" not in proc.stderr


def _procs_with(text: str) -> list[int]:
    """Pids of live (not zombie) processes whose command line contains `text`."""
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            state = (entry / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if text in cmdline and state != "Z":
            pids.append(int(entry.name))
    return pids


def _ppid(pid: int) -> int | None:
    try:
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
    except OSError:
        return None


class _Experiment:
    """`vtt experiment SPEC` as a real process; its stderr in a file."""

    def __init__(self, spec: Path, log: Path, *extra: str):
        self.log = log
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "services.cli", "experiment", str(spec), *extra],
            cwd=REPO, stdout=subprocess.DEVNULL, stderr=log.open("w"))

    def text(self) -> str:
        return self.log.read_text(errors="replace")

    def wait_for_child(self, run_dir: Path, timeout: float = 120) -> int:
        """The pid of the running child of `run_dir`, once it is inside `vtt local`'s run
        (its config.json written)."""
        import re
        import time

        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = re.search(rf"(?:start |resume) {run_dir.name} \(pid (\d+)\)", self.text())
            if m and (run_dir / "config.json").exists():
                return int(m.group(1))
            assert self.proc.poll() is None, self.text()[-3000:]
            time.sleep(0.1)
        raise AssertionError(f"no running child within {timeout}s:\n{self.text()[-3000:]}")


@pytest.mark.slow
def test_a_signal_stops_the_children_and_a_restart_runs_them_again(tmp_path):
    """SIGTERM, then on the restart SIGINT: the experiment forwards the stop to its real
    `vtt local` child, waits for it, leaves the run unfinished and exits 128 + signal; no
    process of the run survives; the restart resumes the interrupted run from the checkpoint
    its stop wrote."""
    import re
    import signal
    import time

    spec = _tiny_spec(tmp_path, minutes=30)
    run_dir = tmp_path / "out" / "runs" / "reach-vtt-full-s0"
    for attempt, sig in enumerate((signal.SIGTERM, signal.SIGINT)):
        log = run_dir / "local.log"
        offset = len(log.read_text()) if log.exists() else 0
        exp = _Experiment(spec, tmp_path / f"experiment{attempt}.log", "--stop-timeout", "30")
        try:
            child = exp.wait_for_child(run_dir)
            assert _ppid(child) == exp.proc.pid  # a real child, running the run
            assert child in _procs_with(str(run_dir))
            assert not (run_dir / "interrupted.json").exists()  # cleared at each start
            # stopped once it trains (its stop checkpoints); a resumed run appends to the log
            deadline = time.monotonic() + 120
            while not re.search(r"\] (pretrain|slac) ", (run_dir / "local.log").read_text()[
                    offset:]):
                assert time.monotonic() < deadline, (run_dir / "local.log").read_text()[-2000:]
                time.sleep(0.2)
            exp.proc.send_signal(sig)
            rc = exp.proc.wait(timeout=90)
        finally:
            if exp.proc.poll() is None:
                exp.proc.kill()
        text = exp.text()
        assert rc == 128 + sig, text[-3000:]
        assert f"interrupted by {sig.name}" in text and "a restart runs it again" in text
        assert _procs_with(str(run_dir)) == [], text[-3000:]  # no child survives
        assert _ppid(child) is None
        assert not (run_dir / "final_eval.json").exists()
        marker = json.loads((run_dir / "interrupted.json").read_text())
        assert marker["reason"] == sig.name and marker["exit_status"] == 0  # it stopped cleanly
        if attempt == 0:
            dry = subprocess.run([sys.executable, "-m", "services.cli", "experiment", str(spec),
                                  "--dry-run"], capture_output=True, text=True, cwd=REPO,
                                 timeout=60)
            assert "reach-vtt-full-s0 (unfinished, to resume)" in dry.stdout
        else:
            assert "resume reach-vtt-full-s0" in text
            assert "vtt local: resumed at learner step" in (run_dir / "local.log").read_text()


def test_stop_children_kills_a_child_that_ignores_sigterm():
    import time

    from services.experiment.grid import stop_children

    ignore = "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); " \
             "print('ready', flush=True); time.sleep(120)"
    polite = "import time; print('ready', flush=True); time.sleep(120)"
    procs = [subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
             for code in (ignore, polite)]
    try:
        for p in procs:
            assert p.stdout.readline().strip() == "ready"
        t0 = time.monotonic()
        codes = stop_children([("stubborn", procs[0]), ("polite", procs[1])], timeout_s=1.0,
                              out=sys.stderr)
        took = time.monotonic() - t0
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
            p.stdout.close()
    assert codes == {"stubborn": -9, "polite": -15}
    assert 1.0 <= took < 5.0
    assert all(p.poll() is not None for p in procs)
