"""`vtt viz env`: a scripted episode as a PNG strip of camera frames over wrench plots.

Shows what the agent sees: every k-th 84x84 frame, upscaled, and below them the six
wrench components (force N, torque Nm) over the episode, with contact steps shaded.
"""

from __future__ import annotations

import argparse
import os

from services.errors import UserError

COMMAND = ("viz", "env")
HELP = "run a scripted episode and write a PNG strip of frames with the wrench plotted"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--task", default="pushing")
    parser.add_argument("--out", default="runs/viz", help="output directory")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=200, help="at most this many steps")
    parser.add_argument("--frames", type=int, default=10, help="frames shown in the strip")
    parser.add_argument("--random", action="store_true", help="random actions, not scripted")


def record(task: str, seed: int, steps: int, scripted: bool = True):
    """Run one episode; returns frames (T+1,3,H,W), wrenches (T+1,6), contacts, success."""
    import numpy as np

    from vtt import envs

    env = envs.make(task, seed=seed)
    try:
        obs, info = env.reset()
        frames, wrenches, contacts = [obs["rgb"]], [obs["wrench"]], [info["contact"]]
        for _ in range(steps):
            a = env.expert_action() if scripted else env.action_space.sample()
            obs, _, terminated, truncated, info = env.step(a)
            frames.append(obs["rgb"])
            wrenches.append(obs["wrench"])
            contacts.append(info["contact"])
            if terminated or truncated:
                break
    finally:
        env.close()
    return np.stack(frames), np.stack(wrenches), np.asarray(contacts), bool(info["success"])


def run(args: argparse.Namespace) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    if args.steps < 1 or args.frames < 1:
        raise UserError("--steps and --frames must be >= 1")
    frames, wrenches, contacts, success = record(args.task, args.seed, args.steps,
                                                 scripted=not args.random)
    n = len(frames)
    picks = np.unique(np.linspace(0, n - 1, min(args.frames, n)).round().astype(int))
    fig = plt.figure(figsize=(1.6 * len(picks), 5.2), dpi=100)
    grid = fig.add_gridspec(3, len(picks), height_ratios=[1.0, 1.0, 1.0])
    for i, k in enumerate(picks):
        ax = fig.add_subplot(grid[0, i])
        ax.imshow(frames[k].transpose(1, 2, 0), interpolation="nearest")
        ax.set_title(f"t={k}" + (" C" if contacts[k] else ""), fontsize=8)
        ax.axis("off")
    steps = np.arange(n)
    for row, (sl, labels, unit) in enumerate(
        ((slice(0, 3), ("Fx", "Fy", "Fz"), "N"), (slice(3, 6), ("Tx", "Ty", "Tz"), "Nm"))
    ):
        ax = fig.add_subplot(grid[row + 1, :])
        for j, label in zip(range(sl.start, sl.stop), labels, strict=True):
            ax.plot(steps, wrenches[:, j], label=label, lw=1)
        for t in np.flatnonzero(contacts):
            ax.axvspan(t - 0.5, t + 0.5, color="orange", alpha=0.15, lw=0)
        for k in picks:
            ax.axvline(k, color="grey", lw=0.4, ls=":")
        ax.set_ylabel(unit)
        ax.set_xlim(0, max(n - 1, 1))
        ax.legend(loc="upper left", fontsize=7, ncol=3)
    ax.set_xlabel("step (shaded: contact)")
    fig.suptitle(f"{args.task} seed {args.seed}: {n - 1} steps, success={success}", fontsize=10)
    fig.tight_layout()
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, f"{args.task}_seed{args.seed}.png")
    fig.savefig(path)
    plt.close(fig)
    print(path)
    return 0
