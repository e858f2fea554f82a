"""`vtt bench representation`: does the latent model learn to see the scene, and how fast?

Collects `--episodes` random-action episodes of a task (`--episode-steps` each), then trains
the SLAC model alone (`SlacAgent.update_model`, cpu preset unless told) on windows drawn from
them, and every `--every` model steps reports, on held-out windows (other reset seeds):

- `image`, `kld`: the model step's loss terms (training batch); the summary's
  `worst_loss_after_first_report` is the largest image + KL of any step after the first
  report, where a blow-up shows (a stable run keeps it near the report's values);
- `posterior_spread`: std across held-out windows of the z1 posterior mean at a window's first
  frame, averaged over dimensions; near 0 the posterior ignores the frames;
- `recon_mse` beside `mean_image_mse`: per-pixel squared error of the decoded posterior
  samples, and that of the best constant guess (the held-out frames' average); a model whose
  error is not below the mean image's decodes the mean scene.
- `moving_recon_mse` beside `moving_mean_image_mse`: the same on the moving part only
  (`vtt.reconstruction`: the pixels where a held-out frame differs from the mean frame); most
  of a frame is static table, so a model can beat the mean image overall while still not
  drawing the hand or the block.

It is the A/B bench of the encoder's representation: fusions (`--fusion`), the model lr
(`--lr`) and any config knob (`--set fusion.patch_init=conv`) on the same frames (`--data`).
Seconds are wall time on this machine; the figures, not the time, are the point.
"""

from __future__ import annotations

import argparse
import json
import time

from services.errors import UserError
from vtt.config import PRESETS

COMMAND = ("bench", "representation")
HELP = "train the latent model alone on random task data: posterior spread, recon vs mean image"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--task", default="reach")
    parser.add_argument("--fusion", default="vtt", choices=("vtt", "concat", "poe", "mult"))
    parser.add_argument("--preset", default="cpu", choices=tuple(PRESETS))
    parser.add_argument("--lr", type=float, default=None,
                        help="the model step's lr, encoder and latent model (default: the preset's)")
    parser.add_argument("--episodes", type=int, default=40, help="random episodes to train on")
    parser.add_argument("--episode-steps", type=int, default=100)
    parser.add_argument("--eval-windows", type=int, default=10, help="held-out windows")
    parser.add_argument("--steps", type=int, default=1500, help="model steps")
    parser.add_argument("--every", type=int, default=250, help="model steps between reports")
    parser.add_argument("--data", default=None,
                        help="an .npz of the episodes: loaded when it exists, else collected and "
                             "saved there (A/Bs on the same frames while the envs change)")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="KEY=VALUE", help="agent config override, as vtt local's "
                        "(e.g. seq_len=1 for a cheap single-transition probe; repeatable)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print one JSON object last")


def _episodes(task: str, count: int, steps: int, seed: int):
    """Random-action episodes that last `steps` (ones that end early are redrawn):
    rgb (N, T+1, 3, 84, 84), wrench (N, T+1, 6), action (N, T, A)."""
    import numpy as np

    from vtt import envs
    from vtt.env_loop import EnvLoop

    loop = EnvLoop([envs.make(task, seed=seed)])
    action_dim = loop.envs[0].action_dim
    rng = np.random.default_rng(seed)
    rgbs, wrenches, actions = [], [], []
    episode_seed = seed
    try:
        while len(rgbs) < count:
            obs, _ = loop.reset(0, seed=episode_seed)
            episode_seed += 1
            rgb, wrench, act = [obs["rgb"]], [obs["wrench"]], []
            for _ in range(steps):
                a = rng.uniform(-1, 1, action_dim).astype(np.float32)
                (t,) = loop.step([a])
                rgb.append(t.obs["rgb"])
                wrench.append(t.obs["wrench"])
                act.append(a)
                if t.ended:
                    break
            if len(act) == steps:
                rgbs.append(np.stack(rgb))
                wrenches.append(np.stack(wrench))
                actions.append(np.stack(act))
    finally:
        loop.close()
    return np.stack(rgbs), np.stack(wrenches).astype(np.float32), np.stack(actions)


def _dataset(args: argparse.Namespace):
    """(train, held-out) episodes: from `--data` when it exists, else collected (and saved to
    `--data` when given)."""
    import os

    import numpy as np

    names = ("rgb", "wrench", "action")
    if args.data and os.path.exists(args.data):
        with np.load(args.data) as f:
            train = tuple(f[f"train_{k}"] for k in names)
            held = tuple(f[f"held_{k}"] for k in names)
        if train[0].shape[:2] != (args.episodes, args.episode_steps + 1) or len(held[0]) != \
                args.eval_windows:
            raise UserError(
                f"--data {args.data} holds {train[0].shape[0]} + {held[0].shape[0]} episodes of "
                f"{train[0].shape[1] - 1} steps; asked for {args.episodes} + "
                f"{args.eval_windows} of {args.episode_steps}")
        print(f"loaded the episodes from {args.data}", flush=True)
        return train, held
    train = _episodes(args.task, args.episodes, args.episode_steps, args.seed)
    held = _episodes(args.task, args.eval_windows, args.episode_steps, args.seed + 100_000)
    if args.data:
        arrays = {f"train_{k}": v for k, v in zip(names, train, strict=True)}
        arrays |= {f"held_{k}": v for k, v in zip(names, held, strict=True)}
        np.savez(args.data, **arrays)
    return train, held


def _windows(data, episodes, starts, seq_len):
    import numpy as np

    rgb, wrench, action = data
    idx = starts[:, None] + np.arange(seq_len + 1)
    e = episodes[:, None]
    n = len(episodes)
    return {
        "rgb": np.ascontiguousarray(rgb[e, idx]),
        "wrench": np.ascontiguousarray(wrench[e, idx]),
        "contact": np.zeros((n, seq_len + 1), np.float32),
        "action": np.ascontiguousarray(action[e, idx[:, :-1]]),
        "reward": np.zeros((n, seq_len), np.float32),
        "done": np.zeros((n, seq_len), np.float32),
    }


def _evaluate(agent, batch, target, moving) -> dict:
    """Scores of the held-out `batch`; `target` its frames in [0, 1], `moving` their mask."""
    from vtt import reconstruction

    images, z1_mean = agent.reconstruct(batch["rgb"], batch["wrench"], batch["action"])
    return {
        "posterior_spread": float(z1_mean[:, 0].std(0).mean()),
        "recon_mse": reconstruction.mse(images, target),
        "moving_recon_mse": reconstruction.moving_mse(images, target, moving),
    }


def run(args: argparse.Namespace) -> int:
    import numpy as np
    import torch

    from services.builder import agent_config, parse_overrides
    from vtt import reconstruction
    from vtt.agent import SlacAgent

    for name in ("episodes", "episode_steps", "eval_windows", "steps", "every", "threads"):
        if getattr(args, name) < 1:
            raise UserError(f"--{name.replace('_', '-')} must be >= 1")
    overrides: dict = {}
    if args.lr is not None:
        overrides["latent"] = {"lr": args.lr}
    for section, value in parse_overrides(args.overrides).items():
        if isinstance(value, dict):
            overrides.setdefault(section, {}).update(value)
        else:
            overrides[section] = value
    cfg = agent_config(args.preset, args.fusion, args.task, seed=args.seed, overrides=overrides)
    if args.episode_steps < cfg.seq_len + 1:
        raise UserError(f"--episode-steps must be > seq_len ({cfg.seq_len})")
    torch.set_num_threads(args.threads)

    t0 = time.perf_counter()
    train, held = _dataset(args)
    rng = np.random.default_rng(args.seed)
    eval_batch = _windows(held, np.arange(args.eval_windows),
                          rng.integers(0, args.episode_steps - cfg.seq_len, args.eval_windows),
                          cfg.seq_len)
    target = eval_batch["rgb"].astype(np.float32) / 255.0
    mean_frame = reconstruction.mean_frame(target)
    mean_image_mse = reconstruction.mean_image_mse(target)
    moving = reconstruction.moving_mask(target, mean_frame)
    moving_mean_image_mse = reconstruction.moving_mse(
        np.broadcast_to(mean_frame, target.shape), target, moving)
    collect_s = time.perf_counter() - t0
    print(f"collected {args.episodes} + {args.eval_windows} episodes of {args.episode_steps} "
          f"steps in {collect_s:.0f}s; mean-image MSE of the held-out windows "
          f"{mean_image_mse:.5f}; moving pixels {moving.mean():.1%}, their mean-image MSE "
          f"{moving_mean_image_mse:.5f}", flush=True)

    agent = SlacAgent(cfg)
    b = cfg.latent.batch_size
    rows = []
    worst = float("-inf")
    t0 = time.perf_counter()
    for step in range(1, args.steps + 1):
        batch = _windows(train, rng.integers(0, args.episodes, b),
                         rng.integers(0, args.episode_steps - cfg.seq_len, b), cfg.seq_len)
        losses = agent.update_model(batch)
        if step > args.every:  # past the first report: a blow-up, not the initial descent
            worst = max(worst, losses["image"] + losses["kld"])
        if step % args.every == 0 or step == args.steps:
            row = {"step": step, "seconds": round(time.perf_counter() - t0, 1),
                   "image": losses["image"], "kld": losses["kld"], **_evaluate(agent, eval_batch, target, moving)}
            rows.append(row)
            print(f"step {step:5d} ({row['seconds']:6.0f}s): image {row['image']:9.0f}  kld "
                  f"{row['kld']:6.1f}  posterior spread {row['posterior_spread']:.3f}  recon MSE "
                  f"{row['recon_mse']:.5f} (mean image {mean_image_mse:.5f})  moving "
                  f"{row['moving_recon_mse']:.5f} ({moving_mean_image_mse:.5f})", flush=True)
    summary = {"task": args.task, "fusion": args.fusion, "preset": args.preset,
               "lr": cfg.latent.lr, "patch_init": cfg.fusion.patch_init,
               "center_patches": cfg.fusion.center_patches,
               "episodes": args.episodes, "episode_steps": args.episode_steps,
               "mean_image_mse": mean_image_mse,
               "moving_mean_image_mse": moving_mean_image_mse,
               "moving_fraction": float(moving.mean()),
               "worst_loss_after_first_report": worst if worst > float("-inf") else None,
               "rows": rows}
    if args.json:
        print(json.dumps(summary))
    return 0
