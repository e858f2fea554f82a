"""The learner's evaluator: deterministic episodes, and the random baseline on the same ones."""

from vtt.agent import SlacAgent
from vtt.config import preset
from vtt.learning.evaluation import Evaluator


def test_random_baseline_is_deterministic_and_differs_from_the_policy():
    cfg = preset("cpu", device="cpu", action_dim=4)  # picking: dx, dy, dz, grip
    ev = Evaluator("picking", cfg, episodes=1, seed=3, max_steps=30)
    try:
        first, again = ev.evaluate_random(), ev.evaluate_random()
        assert first["success_rate"] == again["success_rate"] == 0.0
        assert first["mean_return"] == again["mean_return"]
        assert first["mean_length"] == 30
        weights = SlacAgent(cfg).actor_weights()
        policy = ev.evaluate(weights)
        assert policy["mean_return"] == ev.evaluate(weights)["mean_return"]
        assert policy["mean_return"] != first["mean_return"]
    finally:
        ev.close()


def test_a_set_stop_ends_an_evaluation_within_a_step():
    import threading

    import pytest

    from vtt.learning.evaluation import EvaluationStopped

    cfg = preset("cpu", device="cpu", action_dim=4)
    ev = Evaluator("picking", cfg, episodes=3, seed=3, max_steps=30, workers=1)
    stop, seen = threading.Event(), []

    def after_episode(done, n, successes):  # the stop arrives as the first episode ends
        seen.append(done)
        stop.set()

    try:
        with pytest.raises(EvaluationStopped, match="after 1 of 3"):
            ev.evaluate_random(progress=after_episode, stop=stop)
        assert seen == [1]  # the second episode never took a step
        assert ev.evaluate_random()["episodes"] == 3  # the evaluator is still usable
    finally:
        ev.close()


def test_better_eval_rule_success_then_return_then_later():
    from vtt.learning.checkpoint import better_eval

    assert better_eval({"success_rate": 0.0, "mean_return": -50.0}, None)
    best = {"success_rate": 0.4, "mean_return": -3.0}
    assert better_eval({"success_rate": 0.6, "mean_return": -90.0}, best)  # success first
    assert not better_eval({"success_rate": 0.2, "mean_return": 20.0}, best)
    assert better_eval({"success_rate": 0.4, "mean_return": -2.0}, best)  # then return
    assert not better_eval({"success_rate": 0.4, "mean_return": -4.0}, best)
    assert better_eval(dict(best), best)  # a tie on both: the later evaluation


def test_resolve_picks_best_when_present_and_names_what_is_missing(tmp_path):
    import pytest
    import torch

    from vtt.learning.checkpoint import resolve, save_best, save_checkpoint

    run = tmp_path / "run"
    state = {"agent": {"w": torch.zeros(1)}, "counters": {"learner_step": 7}, "config": {}}
    save_checkpoint(run / "checkpoints", state)
    assert resolve(run).name == "latest.pt"  # no evaluation yet: the latest
    with pytest.raises(FileNotFoundError, match="best.pt"):
        resolve(run, "best")
    with pytest.raises(ValueError, match="best"):
        save_best(run / "checkpoints", state)  # a best checkpoint needs its evaluation record
    save_best(run / "checkpoints", {**state, "best": {"success_rate": 0.5, "mean_return": 1.0}})
    assert resolve(run).name == resolve(run / "checkpoints").name == "best.pt"
    assert resolve(run, "latest").name == "latest.pt"
    with pytest.raises(ValueError, match="--which"):
        resolve(run / "checkpoints" / "latest.pt", "best")
    with pytest.raises(ValueError, match="which"):
        resolve(run, "newest")
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        resolve(tmp_path / "nothing")


def test_learner_keeps_the_best_evaluation_and_vtt_eval_reproduces_it(tmp_path, capsys):
    """Real evaluations of different actor weights: best.pt holds the best by the rule, a
    tie goes to the later one, and `vtt eval` of best.pt (same episodes) scores exactly it."""
    import json

    import torch

    from services.builder import agent_config
    from services.cli import main
    from services.learner.config import LearnerConfig
    from services.learner.learner import Learner

    cfg = agent_config("tiny", "vtt", "reach")
    learner = Learner(None, LearnerConfig(run="t", task="reach", run_dir=str(tmp_path),
                                          eval_episodes=1, eval_seed=10_000), cfg)
    results = []
    try:
        for k in range(4):  # a different actor each time, at a later learner step
            torch.manual_seed(k)
            for p in learner.agent.actor.parameters():
                p.data.normal_(0.0, 0.3)
            learner.counters["learner_step"] += 10
            r = learner.evaluate()
            results.append((r["success_rate"], r["mean_return"], learner.counters["learner_step"]))
        assert len({r[:2] for r in results}) > 1  # the actors differ in what they score
        expected = results[0]
        for r in results[1:]:
            if r[:2] >= expected[:2]:
                expected = r
        best = torch.load(tmp_path / "checkpoints" / "best.pt", weights_only=True)
        assert best["counters"]["learner_step"] == best["best"]["learner_step"] == expected[2]
        assert (best["best"]["success_rate"], best["best"]["mean_return"]) == expected[:2]
        assert learner.summary()["best_eval"]["learner_step"] == expected[2]
        # the best weights again, later: a tie on both, so the later evaluation becomes best
        learner.agent.load_state_dict(best["agent"])
        learner.counters["learner_step"] += 10
        again = learner.evaluate()
        assert (again["success_rate"], again["mean_return"]) == expected[:2]
        best = torch.load(tmp_path / "checkpoints" / "best.pt", weights_only=True)
        assert best["best"]["learner_step"] == learner.counters["learner_step"]
        learner.checkpoint()  # latest.pt, which also carries the best record (resume)
    finally:
        learner.close()
    assert main(["eval", str(tmp_path), "--episodes", "1", "--seed", "10000", "--json"]) == 0
    got = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert got["which"] == "best" and (got["success_rate"], got["mean_return"]) == expected[:2]
    latest = torch.load(tmp_path / "checkpoints" / "latest.pt", weights_only=True)
    assert latest["best"] == best["best"]
    assert main(["eval", str(tmp_path), "--which", "latest", "--episodes", "1", "--random",
                 "--json"]) == 0
    got = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert got["which"] == "latest" and got["learner_step"] == latest["counters"]["learner_step"]
    assert 0.0 <= got["random_success_rate"] <= 1.0


def test_door_is_evaluated_closed_periodically_and_at_the_end(tmp_path):
    """The learner's periodic evaluation and the held-out one start the door closed (the
    reference's evaluation), say so in their records, and the training start stays open."""
    import json

    from services.builder import agent_config
    from services.learner.config import LearnerConfig
    from services.learner.learner import Learner
    from vtt import envs
    from vtt.learning.evaluation import held_out_evaluation

    cfg = agent_config("tiny", "vtt", "door")
    learner = Learner(None, LearnerConfig(run="t", task="door", run_dir=str(tmp_path),
                                          eval_episodes=1, eval_seed=10_000, eval_workers=1),
                      cfg)
    try:
        learner.evaluate()
        periodic = learner.core.last_eval_answer
        assert periodic["env_overrides"] == {"curriculum": False}
        assert periodic["episodes"]["start"] == [{"hinge_angle": 0.0}]
        learner.checkpoint()
    finally:
        learner.close()
    final = held_out_evaluation(tmp_path, "door", episodes=1, seed=1_000_000, workers=1)
    assert final["eval_env_overrides"] == {"curriculum": False}
    for label in ("policy", "random"):
        assert [r["start"] for r in final["episode_records"][label]] == [{"hinge_angle": 0.0}]
    assert json.loads((tmp_path / "final_eval.json").read_text())["eval_env_overrides"] == {
        "curriculum": False}
    train = envs.make("door", seed=1_000_000)  # the training start: U(0, 0.6) rad open
    try:
        angles = [train.reset(seed=1_000_000 + k)[1]["hinge_angle"] for k in range(4)]
    finally:
        train.close()
    assert all(0.0 <= a <= 0.6 for a in angles) and max(angles) > 0.05


def test_the_random_policys_held_out_episodes_are_reused_by_the_next_run(tmp_path):
    """Two runs in two folders: the second reads the random policy's episodes from the
    user's cache, where the first left them (the same figures and records); other seeds miss
    it."""
    import json
    import shutil

    from services.builder import agent_config
    from services.learner.config import LearnerConfig
    from services.learner.learner import Learner
    from vtt.learning.evaluation import held_out_evaluation

    first = tmp_path / "runs" / "reach-s0"
    learner = Learner(None, LearnerConfig(run="t", task="reach", run_dir=str(first),
                                          eval_episodes=1, eval_workers=1),
                      agent_config("tiny", "vtt", "reach"))
    try:
        learner.checkpoint()
    finally:
        learner.close()
    second = tmp_path / "elsewhere" / "reach-s1"
    shutil.copytree(first, second)
    kw = {"episodes": 2, "seed": 1_000_000, "workers": 1, "video_episodes": 0}
    a = held_out_evaluation(first, "reach", **kw)
    b = held_out_evaluation(second, "reach", **kw)
    assert not a["random_cached"] and b["random_cached"]
    assert b["random_success"] == a["random_success"] and b["random_return"] == a["random_return"]
    assert b["episode_records"]["random"] == a["episode_records"]["random"]
    assert len(list((tmp_path / "cache" / "random-baseline").glob("*.json"))) == 1
    assert json.loads((second / "final_eval.json").read_text())["random_cached"] is True
    other = held_out_evaluation(second, "reach", **{**kw, "seed": 2_000_000})
    assert not other["random_cached"]


def test_the_random_baselines_cache_is_the_users_unless_it_cannot_be_written(tmp_path,
                                                                            monkeypatch):
    from vtt.learning.baseline_cache import folder_for

    run = tmp_path / "runs" / "r"
    monkeypatch.setenv("VTT_CACHE_DIR", str(tmp_path / "mine"))
    assert folder_for(run) == tmp_path / "mine" / "random-baseline"
    monkeypatch.delenv("VTT_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert folder_for(run) == tmp_path / "xdg" / "vtt" / "random-baseline"
    blocked = tmp_path / "blocked"
    blocked.write_text("a file, not a folder")
    monkeypatch.setenv("VTT_CACHE_DIR", str(blocked))
    assert folder_for(run) == (tmp_path / "runs" / ".random-baseline").resolve()
