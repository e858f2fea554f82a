"""`vtt viz attention`: PNG heatmaps of a transformer fusion's attention on a contact frame.

Rolls a task's scripted controller until the env flags contact (else takes the frame of
peak force within `--steps`), encodes that frame with the VTT (or MulT) encoder, random or
loaded from a safetensors file of the encoder's state dict, or the trained encoder of a
learner checkpoint (`--checkpoint` FILE or run folder: best.pt when present, else latest.pt,
`--which best|latest` to choose, as `vtt eval`), and writes, as in the paper:

- `attention_overlay.png`: the frame, then the attention of the contact, force and torque
  tokens (and the alignment token) onto the 6x6 image patches, overlaid on the frame;
- `attention_matrix.png`: the full T x T (40 x 40) head-averaged matrix of the layer;
- `frame.png`: the frame itself.
"""

from __future__ import annotations

import argparse
import json
import os

from services.commands.viz_reconstruction import WHICH, load_viz_checkpoint
from services.errors import UserError

COMMAND = ("viz", "attention")
HELP = "write PNG heatmaps of the VTT attention (contact/tactile tokens onto image patches)"

QUERY_TOKENS = ("contact", "force", "torque", "align")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--weights", default=None,
                        help="safetensors file of the encoder state dict (default: random init)")
    parser.add_argument("--checkpoint", default=None,
                        help="a learner checkpoint file, or a run folder (its checkpoints/"
                             "best.pt when present, else latest.pt; see --which): the trained "
                             "encoder and its config; overrides --weights/--preset")
    parser.add_argument("--which", choices=WHICH, default=None,
                        help="with --checkpoint of a run folder: the best-eval or the latest "
                             "checkpoint (default: best when present), as vtt eval")
    parser.add_argument("--preset", default="cpu", help="config preset (paper, real, cpu)")
    parser.add_argument("--fusion", default="vtt", choices=("vtt", "mult"))
    parser.add_argument("--task", default="pushing")
    parser.add_argument("--seed", type=int, default=0, help="env seed and random-init seed")
    parser.add_argument("--steps", type=int, default=200, help="at most this many env steps")
    parser.add_argument("--layer", type=int, default=-1, help="transformer block (-1: last)")
    parser.add_argument("--out", default="runs/viz", help="output directory")
    parser.add_argument("--json", action="store_true", help="print a JSON summary last")


def contact_frame(task: str, seed: int, steps: int):
    """Roll the scripted controller to the first frame flagged `contact`; if none is, the
    frame of largest force norm. Returns (rgb, wrench, step, contact)."""
    import numpy as np

    from vtt import envs

    env = envs.make(task, seed=seed)
    try:
        obs, info = env.reset(seed=seed)
        best, best_force = (obs, 0, False), -1.0
        for step in range(steps + 1):
            if step:
                obs, _, terminated, truncated, info = env.step(env.expert_action())
            if info["contact"]:
                best = (obs, step, True)
                break
            force = float(np.linalg.norm(obs["wrench"][:3]))
            if force > best_force:
                best, best_force = (obs, step, False), force
            if step and (terminated or truncated):
                break
        obs, step, contact = best
        return obs["rgb"], obs["wrench"], step, contact
    finally:
        env.close()


def load_encoder(fusion: str, preset_name: str, weights: str | None, seed: int):
    """The encoder, random (seeded) or with the state dict in `weights` (an `encoder.`
    prefix on every key, as in a bundle of agent weights, is stripped)."""
    from vtt.config import preset
    from vtt.models import make_encoder

    encoder = make_encoder(preset(preset_name, fusion={"name": fusion}).fusion, seed=seed)
    if weights:
        from safetensors.torch import load_file

        state = load_file(weights)
        if state and all(k.startswith("encoder.") for k in state):
            state = {k[len("encoder."):]: v for k, v in state.items()}
        missing, unexpected = encoder.load_state_dict(state, strict=False)
        if missing or unexpected:
            raise UserError(
                f"{weights} does not hold a {fusion!r} encoder of preset {preset_name!r}: "
                f"missing {missing[:5]}..., unexpected {unexpected[:5]}..."
            )
    return encoder.eval()


def load_checkpoint_encoder(path: str, which: str | None = None):
    """The trained encoder of a learner checkpoint (a file, or a run folder: best.pt when
    present, else latest.pt; `which` picks one), its fusion name, the file and which it is."""
    from vtt.config import from_dict
    from vtt.models import make_encoder

    file, which, state = load_viz_checkpoint(path, which)
    cfg = from_dict(state["config"])
    encoder = make_encoder(cfg.fusion)
    encoder.load_state_dict(state["agent"]["encoder"])
    return encoder.eval(), cfg.fusion.name, file, which


def run(args: argparse.Namespace) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    import torch

    if args.steps < 0:
        raise UserError("--steps must be >= 0")
    file = which = None
    if args.which is not None and not args.checkpoint:
        raise UserError("--which needs --checkpoint (a run folder)")
    if args.checkpoint:
        encoder, args.fusion, file, which = load_checkpoint_encoder(args.checkpoint, args.which)
        if args.fusion not in ("vtt", "mult"):
            raise UserError(f"{args.checkpoint} holds a {args.fusion!r} encoder: no attention")
        args.preset = "trained"
    else:
        encoder = load_encoder(args.fusion, args.preset, args.weights, args.seed)
    rgb, wrench, step, contact = contact_frame(args.task, args.seed, args.steps)
    try:
        weights = encoder.attention(
            torch.from_numpy(np.ascontiguousarray(rgb))[None],
            torch.from_numpy(np.asarray(wrench, dtype=np.float32))[None],
            layer=args.layer,
        )[0].numpy()
    except ValueError as exc:
        raise UserError(str(exc)) from exc
    names, grid = encoder.token_names, encoder.grid
    image_slice = slice(2, 2 + grid * grid)
    os.makedirs(args.out, exist_ok=True)
    frame = rgb.transpose(1, 2, 0)
    layer = args.layer % len(encoder.blocks)
    title = f"{args.fusion} {args.preset} layer {layer}, {args.task} step {step}" + (
        " (contact)" if contact else " (no contact flagged: peak force)"
    )

    plt.imsave(os.path.join(args.out, "frame.png"), frame)

    fig, axes = plt.subplots(1, 1 + len(QUERY_TOKENS), figsize=(2.6 * (1 + len(QUERY_TOKENS)), 3))
    axes[0].imshow(frame)
    axes[0].set_title("frame", fontsize=9)
    size = frame.shape[0]
    for ax, token in zip(axes[1:], QUERY_TOKENS, strict=True):
        patch_map = weights[names.index(token), image_slice].reshape(grid, grid)
        ax.imshow(frame)
        ax.imshow(patch_map, cmap="jet", alpha=0.5, interpolation="bilinear",
                  extent=(-0.5, size - 0.5, size - 0.5, -0.5))
        ax.set_title(f"{token} -> patches\n(sum {patch_map.sum():.2f})", fontsize=9)
    for ax in axes:
        ax.axis("off")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    overlay = os.path.join(args.out, "attention_overlay.png")
    fig.savefig(overlay, dpi=100)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 6.2))
    shown = ax.imshow(weights, cmap="viridis")
    short = [n.replace("patch_", "p") for n in names]
    ticks = [i for i, n in enumerate(names) if not n.startswith("patch_") or n.endswith("_0")]
    ax.set_xticks(ticks, [short[i] for i in ticks], rotation=90, fontsize=7)
    ax.set_yticks(ticks, [short[i] for i in ticks], fontsize=7)
    ax.set_xlabel("key token")
    ax.set_ylabel("query token")
    ax.set_title(title, fontsize=9)
    fig.colorbar(shown, ax=ax, fraction=0.046)
    fig.tight_layout()
    matrix = os.path.join(args.out, "attention_matrix.png")
    fig.savefig(matrix, dpi=100)
    plt.close(fig)

    summary = {
        "files": [os.path.join(args.out, "frame.png"), overlay, matrix],
        "task": args.task, "step": step, "contact": contact, "layer": layer,
        "fusion": args.fusion, "preset": args.preset, "weights": args.weights,
        "checkpoint": args.checkpoint, "checkpoint_file": None if file is None else str(file),
        "which": which,
        "contact_to_image": float(weights[names.index("contact"), image_slice].sum()),
        "tactile_to_image": float(weights[-2:, image_slice].sum(-1).mean()),
    }
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"wrote {', '.join(summary['files'])}")
    return 0
