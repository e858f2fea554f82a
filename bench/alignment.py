"""`vtt bench alignment`: has a checkpoint's alignment head learned to tell paired vision and
touch from mismatched ones?

Draws `--pairs` frames uniformly from a run's replay log (or a demonstration set, `--data`),
each with a partner frame drawn uniformly from the other episodes, and scores with the
checkpoint's encoder P(aligned) of each frame with its own wrench (aligned) and with its
partner's (misaligned: the same image, the wrench of another episode, as the training's
misaligned pairs). It reports:

- `auc`: ROC AUC of P(aligned), aligned frames against misaligned ones (0.5: chance, what a
  head stuck at ln 2 gives);
- `bce`: the balanced alignment BCE on these pairs (ln 2 = 0.693 at chance; the training's
  `alignment/align` is the misaligned half of it under the shared step);
- `auc_contact_disagree` / `auc_contact_agree`: the same AUC with only the misaligned pairs
  whose two frames disagree on contact (one touches, the other not) or agree; and
  `contact_disagree_share`, the share of pairs that disagree. A wrench says little about an
  image where neither frame touches anything, so that share is roughly what a perfect head
  could separate, and the disagreeing AUC where a trained head should be well above 0.5;
- `mean_p_aligned` / `mean_p_misaligned`: the mean P(aligned) of each side.

The frames are the run's own training data: it measures what the head fitted, not how it
generalises (`vtt bench guard` scores fresh episodes with injected faults). `--untrained`
scores the same pairs with the checkpoint's config freshly initialised (the chance
baseline); `--plot FILE` draws the P(aligned) histograms of the three groups. The last line
of stdout is one JSON object (`--json`).
"""

from __future__ import annotations

import argparse
import json
import sys

COMMAND = ("bench", "alignment")
OMP_PASSIVE = True
HELP = "ROC AUC of a checkpoint's alignment head on its run's replay: aligned vs mismatched"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from services.builder import positive_int

    p.add_argument("--checkpoint", required=True, help="a checkpoint file or a run folder")
    p.add_argument("--which", choices=("best", "latest"), default=None)
    p.add_argument("--data", default=None,
                   help="a replay log, a run folder or a demonstration set (default: the "
                        "checkpoint's run folder)")
    p.add_argument("--pairs", type=positive_int, default=1024)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--untrained", action="store_true",
                   help="the checkpoint's config with freshly initialised weights")
    p.add_argument("--plot", default=None, help="write the P(aligned) histograms (PNG)")
    p.add_argument("--threads", type=positive_int, default=1)
    p.add_argument("--json", action="store_true", help="end with one JSON line")


def draw_pairs(episodes: list, n: int, rng) -> dict:
    """`n` frames uniform over all frames of `episodes`, each with a partner frame uniform
    over the frames of the other episodes: {"rgb", "wrench", "partner_wrench", "contact",
    "partner_contact", "episode", "partner_episode"} (numpy, n rows)."""
    import numpy as np

    if len(episodes) < 2:
        raise ValueError(f"misaligned pairs need frames of two episodes; the data holds "
                         f"{len(episodes)}")
    lengths = np.array([len(ep.contact) for ep in episodes])
    cum = np.cumsum(lengths)
    start = cum - lengths
    frame = rng.integers(0, cum[-1], size=n)
    ep = np.searchsorted(cum, frame, side="right")
    r = rng.integers(0, cum[-1] - lengths[ep])  # an index among the other episodes' frames
    r = r + lengths[ep] * (r >= start[ep])  # ... skipping the frame's own episode
    partner_ep = np.searchsorted(cum, r, side="right")

    def take(field, eps, idx):
        return np.stack([getattr(episodes[e], field)[i] for e, i in zip(eps, idx, strict=True)])

    t, pt = frame - start[ep], r - start[partner_ep]
    return {"rgb": take("rgb", ep, t), "wrench": take("wrench", ep, t).astype(np.float32),
            "partner_wrench": take("wrench", partner_ep, pt).astype(np.float32),
            "contact": take("contact", ep, t).astype(bool),
            "partner_contact": take("contact", partner_ep, pt).astype(bool),
            "episode": ep, "partner_episode": partner_ep}


def figures(p_aligned, p_misaligned, disagree) -> dict:
    """The module docstring's figures from the two sides' P(aligned) and the misaligned
    pairs' contact disagreement."""
    import numpy as np

    from vtt.guard import roc_auc

    eps = 1e-7
    bce = -0.5 * (np.mean(np.log(np.clip(p_aligned, eps, 1.0)))
                  + np.mean(np.log(np.clip(1.0 - p_misaligned, eps, 1.0))))
    return {
        "auc": roc_auc(p_aligned, p_misaligned),
        "bce": float(bce),
        "auc_contact_disagree": roc_auc(p_aligned, p_misaligned[disagree]),
        "auc_contact_agree": roc_auc(p_aligned, p_misaligned[~disagree]),
        "contact_disagree_share": float(np.mean(disagree)),
        "mean_p_aligned": float(np.mean(p_aligned)),
        "mean_p_misaligned": float(np.mean(p_misaligned)),
    }


def plot(path, p_aligned, p_misaligned, disagree, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    bins = np.linspace(0.0, 1.0, 41)
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    groups = (("aligned", p_aligned), ("misaligned, contact agrees", p_misaligned[~disagree]),
              ("misaligned, contact disagrees", p_misaligned[disagree]))
    for label, values in groups:
        if len(values):  # a group may be empty (no frame touches anything)
            ax.hist(values, bins=bins, alpha=0.55, density=True, label=f"{label} ({len(values)})")
    ax.set_xlabel("P(aligned) from the alignment head")
    ax.set_ylabel("density")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    import time
    from pathlib import Path

    import numpy as np

    from services.builder import set_torch_threads
    from services.data.demos import DemoError
    from services.data.export import source_episodes
    from services.errors import UserError
    from vtt.agent import SlacAgent
    from vtt.config import from_dict
    from vtt.guard import has_alignment_head, sigmoid
    from vtt.learning.checkpoint import load_checkpoint, resolve

    set_torch_threads(args.threads)
    t0 = time.monotonic()
    try:
        file = resolve(args.checkpoint, args.which)
        state = load_checkpoint(file)
        cfg = from_dict(state["config"])
        cfg.device = "cpu"
        if not (has_alignment_head(cfg.fusion.name) and cfg.alignment_loss):
            raise ValueError(f"{file}: fusion {cfg.fusion.name!r} "
                             f"(alignment_loss={cfg.alignment_loss}) has no alignment head")
        agent = SlacAgent(cfg)
        if not args.untrained:
            agent.load_state_dict(state["agent"])
        data = Path(args.data) if args.data else (
            Path(args.checkpoint) if Path(args.checkpoint).is_dir() else file.parent.parent)
        task, episodes, what = source_episodes(data)
        pairs = draw_pairs(episodes, args.pairs, np.random.default_rng(args.seed))
    except (ValueError, FileNotFoundError, DemoError) as e:
        raise UserError(str(e)) from e
    p_al = sigmoid(agent.align_logits(pairs["rgb"], pairs["wrench"]))
    p_mis = sigmoid(agent.align_logits(pairs["rgb"], pairs["partner_wrench"]))
    disagree = pairs["contact"] != pairs["partner_contact"]
    result = {
        "checkpoint": str(file), "untrained": bool(args.untrained), "task": task,
        "env_steps": int(state.get("env_steps", 0)),
        "alignment_step": getattr(cfg, "alignment_step", None),
        "data": str(data), "episodes": len(episodes), "frames": int(sum(len(e.contact)
                                                                      for e in episodes)),
        "pairs": args.pairs, "seed": args.seed,
        "touching_share": float(np.mean(pairs["contact"])),
        **figures(p_al, p_mis, disagree),
        "wall_s": round(time.monotonic() - t0, 1),
    }
    if args.plot:
        plot(args.plot, p_al, p_mis, disagree,
             f"{task}, {file.parent.parent.name}/{file.name}"
             f"{' (untrained)' if args.untrained else ''}: AUC {result['auc']:.2f}")
        result["plot"] = args.plot
    print(f"alignment head on {result['pairs']} pairs of {len(episodes)} episodes ({task}): "
          f"AUC {result['auc']:.3f} (contact disagrees {result['contact_disagree_share']:.0%}"
          f": {_fmt(result['auc_contact_disagree'])}, agrees: "
          f"{_fmt(result['auc_contact_agree'])}), BCE {result['bce']:.3f} (chance 0.693)",
          file=sys.stderr if args.json else sys.stdout)
    if args.json:
        print(json.dumps(result))
    return 0


def _fmt(v) -> str:
    return "n/a" if v is None else f"{v:.3f}"
