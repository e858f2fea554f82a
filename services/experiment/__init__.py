"""Experiment grids: tasks x fusions x ablations x seeds as `vtt local` processes at one budget.

    spec = load_spec("experiments/reach_vtt.toml")       # SpecError names a bad key
    runs = plan(spec)                                    # one Run per grid cell and seed
    run_grid(spec, runs, jobs=1)                         # skips finished runs
    report(spec, runs)                                   # table.md, table.json, figure

A spec is a TOML file (read with `tomllib`):

    name = "pushing_vtt_concat"        # optional: the file's stem
    out = "runs/experiments/pushing"   # optional: runs/experiments/<name> (from the cwd)
    description = "free text"          # optional
    tasks = ["pushing"]
    fusions = ["vtt", "concat"]
    seeds = [0, 1]
    preset = "cpu"                     # optional: cpu

    [budget]
    steps = 6000                       # the env-step budget of every run (`--steps`), or
    # minutes = 150                    # a wall-clock budget (`--minutes`): one of the two
    marks = 2000                       # optional: 2000, the table's env-step columns
    final_eval_episodes = 100          # optional: 100 (`--final-eval-episodes`)
    args = ["--min-steps", "1000"]     # optional: more `vtt local` arguments for every run
    set = ["sac.batch_size=64"]        # optional: `--set` overrides for every run

    [ablations.no_contact]             # optional: one variant "full" with no switch
    contact_loss = false

Ablation switches, each mapped onto the agent config through `vtt local --set`:
`contact_loss = false` -> `contact_loss=false` (no BCE on the contact token);
`alignment_loss = false` -> `alignment_loss=false` (no alignment token loss, no misaligned
step); `compression = N` -> `fusion.compression=N` (VTT's per-token compression d -> d/N;
1 = none); `param_matched = true` -> `fusion.cnn_channels=<width>`, the concat / PoE CNN
width whose encoder parameter count is closest to the VTT's at the same preset and overrides
(`vtt.models.match_parameters`; a no-op for vtt and mult); `set = [...]` -> more overrides;
`args = [...]` -> more `vtt local` arguments for this variant's runs, after budget.args (e.g.
`["--demos", "runs/demos/pushing20", "--demo-ratio", "0.5"]`: what is not an agent knob).

Every run is a folder `<out>/runs/<task>-<fusion>-<ablation>-s<seed>/` (the `vtt local`
run folder, with its `local.log`, the `command.json` that launched it, its TensorBoard events
and videos/: `tensorboard --logdir <out>` shows the arms and seeds side by side). A run is finished
when its `final_eval.json` exists; a restart skips finished runs and resumes unfinished ones
that hold a checkpoint (`vtt local --resume`: the learner from its checkpoint, the replay
from its saved chunks, the wall-clock budget counting the earlier segments; a run whose
spec changed since is refused by `vtt local` and fails, naming the fields: delete its folder
to start it afresh); an unfinished run without a checkpoint starts afresh (its partial
folder is replaced). SIGTERM or SIGINT (Ctrl-C) stops the experiment:
the runner sends SIGTERM to every running child, waits `stop_timeout_s` (then SIGKILL; a
second signal kills at once), writes `interrupted.json` into each stopped run's folder (and
moves away a final_eval.json of a child that did not exit cleanly), so a restart runs them
again, and raises `Interrupted` (`vtt experiment` exits 128 + the signal number). Results, in `<out>/`: `table.md` and `table.json`
(per task x fusion x ablation: final success mean and std over seeds, the std with ddof=1, 0
for one seed; final return; the random policy on the same held-out episodes; env steps to
50% and 80% eval success, the first periodic evaluation of each seed at or above the
threshold, averaged over the seeds that got there, with how many did) and
`success_vs_steps.png` (the paper's figure: periodic eval success against env steps, mean and
a +-1 std band over seeds per fusion, one panel per task; the dashed line is the random
policy on the same periodic episodes, each run's `baseline.json`, averaged).
"""
