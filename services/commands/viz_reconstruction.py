"""`vtt viz reconstruction`: what the latent model of a learner checkpoint sees.

`--checkpoint` is a checkpoint file or a run folder; a run folder resolves as in `vtt eval`
(`vtt.learning.checkpoint.resolve`): its best.pt when present, else latest.pt, or the
one `--which best|latest` names. A missing folder or checkpoint is a one-line error.

Rolls `--windows` episodes of the task (reset seeds `--seed`, `--seed`+1, ...) for S steps
(the checkpoint's `seq_len`) with actions that drift toward the scripted controller's plus
uniform noise, filters each window through the fusion encoder and the z1/z2 posterior, and
decodes every posterior sample. Writes `reconstruction.png` (per window: the frames, then
their reconstructions) and prints a summary with three numbers that tell a working latent
model from a collapsed one:

- `recon_mse`: per-pixel mean squared error of the reconstructions;
- `mean_image_mse`: the same error of the best constant guess, the average frame of all
  windows; a model whose `recon_mse` is not clearly below it decodes the mean scene;
- `posterior_spread`: the std across windows of the z1 posterior mean at the first frame,
  averaged over dimensions; near 0, the posterior ignores the frames.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from services.errors import UserError

COMMAND = ("viz", "reconstruction")
WHICH = ("best", "latest")  # vtt.learning.checkpoint.WHICH (not imported: --help stays fast)
HELP = "write frames vs the latent model's reconstructions of a learner checkpoint (PNG + MSE)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", required=True,
                        help="a learner checkpoint file, or a run folder (its checkpoints/"
                             "best.pt when present, else latest.pt; see --which)")
    parser.add_argument("--which", choices=WHICH, default=None,
                        help="for a run folder: the best-eval or the latest checkpoint "
                             "(default: best when present), as vtt eval")
    parser.add_argument("--task", default=None,
                        help="task to roll (default: the run's task from its config.json, "
                             "else reach)")
    parser.add_argument("--windows", type=int, default=4, help="episodes (rows) to show")
    parser.add_argument("--seed", type=int, default=0, help="first reset seed")
    parser.add_argument("--out", default="runs/viz", help="output directory")
    parser.add_argument("--json", action="store_true", help="print a JSON summary last")


def load_viz_checkpoint(checkpoint: str, which: str | None):
    """(file, "best" | "latest" | "file", state) of `checkpoint` (a file, or a run folder or
    its checkpoints/ folder: best.pt when present, else latest.pt; `which` picks one), as
    `vtt eval` resolves it (`vtt.learning.checkpoint.resolve`); a missing or unreadable
    one is a UserError."""
    from vtt.learning.checkpoint import BEST, LATEST, load_checkpoint, resolve

    try:
        file = resolve(checkpoint, which)
        state = load_checkpoint(file)
    except (FileNotFoundError, ValueError) as exc:
        raise UserError(str(exc)) from exc
    return file, {BEST: "best", LATEST: "latest"}.get(file.name, "file"), state


def _run_task(checkpoint: str) -> str | None:
    """The task named in the run folder's config.json (written by vtt local / vtt learner)."""
    path = Path(checkpoint)
    for folder in (path, path.parent, path.parent.parent):
        config = folder / "config.json"
        if config.is_file():
            data = json.loads(config.read_text())
            for section in ("local", "learner"):
                task = data.get(section, {}).get("task") if isinstance(data, dict) else None
                if task:
                    return task
    return None


def rollout_windows(task: str, windows: int, seq_len: int, seed: int):
    """(rgb uint8 (W, S+1, 3, 84, 84), wrench (W, S+1, 6), action (W, S, A)); episodes that
    end early repeat their last frame with zero actions (as the replay pads starts)."""
    import numpy as np

    from vtt import envs
    from vtt.env_loop import EnvLoop

    env = envs.make(task, seed=seed)
    loop = EnvLoop([env])
    rng = np.random.default_rng(seed)
    rgbs, wrenches, actions = [], [], []
    try:
        for w in range(windows):
            obs, _ = loop.reset(0, seed=seed + w)
            rgb, wrench, act = [obs["rgb"]], [obs["wrench"]], []
            for _ in range(seq_len):
                if loop.active[0]:
                    noise = rng.uniform(-0.5, 0.5, env.action_dim)
                    a = np.clip(0.5 * env.expert_action() + noise, -1, 1).astype(np.float32)
                    (t,) = loop.step([a])
                    if t.ended:
                        loop.idle(0)
                else:  # the episode ended: its last frame again, a zero action
                    a = np.zeros(env.action_dim, np.float32)
                rgb.append(loop.obs[0]["rgb"])
                wrench.append(loop.obs[0]["wrench"])
                act.append(a)
            rgbs.append(np.stack(rgb))
            wrenches.append(np.stack(wrench))
            actions.append(np.stack(act))
    finally:
        loop.close()
    return np.stack(rgbs), np.stack(wrenches).astype(np.float32), np.stack(actions)


def run(args: argparse.Namespace) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    import torch

    from vtt import reconstruction
    from vtt.agent import SlacAgent
    from vtt.config import from_dict
    from vtt.envs import ACTION_DIMS

    if args.windows < 1:
        raise UserError("--windows must be >= 1")
    file, which, state = load_viz_checkpoint(args.checkpoint, args.which)
    cfg = from_dict(state["config"])
    cfg.device = "cpu"
    task = (args.task or _run_task(args.checkpoint)
            or state.get("learner", {}).get("task") or "reach")
    if ACTION_DIMS.get(task) != cfg.action_dim:
        raise UserError(f"the checkpoint acts in {cfg.action_dim} dimensions; task {task!r} "
                         f"takes {ACTION_DIMS.get(task)}")
    agent = SlacAgent(cfg)
    agent.load_state_dict(state["agent"])

    rgb, wrench, action = rollout_windows(task, args.windows, cfg.seq_len, args.seed)
    images, z1_mean = agent.reconstruct(rgb, wrench, action,
                                        torch.Generator().manual_seed(args.seed))
    target = rgb.astype(np.float32) / 255.0
    recon_mse = reconstruction.mse(images, target)
    mean_image_mse = reconstruction.mean_image_mse(target)
    spread = float(z1_mean[:, 0].std(axis=0).mean()) if args.windows > 1 else float("nan")

    os.makedirs(args.out, exist_ok=True)
    cols = rgb.shape[1]
    fig, axes = plt.subplots(2 * args.windows, cols, figsize=(1.2 * cols, 2.5 * args.windows),
                             squeeze=False)
    for w in range(args.windows):
        for t in range(cols):
            axes[2 * w, t].imshow(rgb[w, t].transpose(1, 2, 0))
            axes[2 * w + 1, t].imshow(images[w, t].transpose(1, 2, 0))
        axes[2 * w, 0].set_ylabel(f"seed {args.seed + w}\nframe", fontsize=7)
        axes[2 * w + 1, 0].set_ylabel("decoded", fontsize=7)
    for ax in axes.flat:
        ax.set_xticks([])
        ax.set_yticks([])
    steps = state.get("counters", {}).get("learner_step", "?")
    fig.suptitle(f"{task}, {cfg.fusion.name}, {which} checkpoint, learner step {steps}: "
                 f"recon MSE {recon_mse:.4f} "
                 f"vs mean-image MSE {mean_image_mse:.4f}", fontsize=8)
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    path = os.path.join(args.out, "reconstruction.png")
    fig.savefig(path, dpi=72)
    plt.close(fig)

    summary = {"file": path, "checkpoint": args.checkpoint, "checkpoint_file": str(file),
               "which": which, "learner_step": steps, "task": task,
               "fusion": cfg.fusion.name, "windows": args.windows,
               "recon_mse": recon_mse, "mean_image_mse": mean_image_mse,
               "posterior_spread": spread}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"wrote {path}: recon MSE {recon_mse:.4f}, mean-image MSE {mean_image_mse:.4f}, "
              f"posterior spread {spread:.3f}")
    return 0
