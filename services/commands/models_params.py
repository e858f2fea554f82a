"""`vtt models params`: parameter counts of every fusion encoder and of the whole agent, per preset.

For each preset and fusion: the encoder, the latent model, the actor, the twin critic (the target
critic is a copy, counted apart), the trained total, and what an actor receives (encoder +
actor head). `--json` ends with one JSON object {preset: {fusion: {part: count}}}.
"""

from __future__ import annotations

import argparse
import json

COMMAND = ("models", "params")
HELP = "parameter counts of every fusion model and of the whole SLAC agent, per preset"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--preset", action="append", help="preset(s) to count (default: all)")
    parser.add_argument("--fusion", action="append", help="fusion(s) to count (default: all)")
    parser.add_argument("--json", action="store_true", help="end with one JSON line")


def counts(preset_name: str, fusion: str) -> dict[str, int]:
    from vtt.agent import SlacAgent
    from vtt.config import preset

    agent = SlacAgent(preset(preset_name, fusion={"name": fusion}, device="cpu"))
    parts = agent.parameter_counts()
    parts["actor_weights"] = parts["encoder"] + parts["actor"]
    return parts


def run(args: argparse.Namespace) -> int:
    import torch

    from vtt.config import FUSIONS, PRESETS

    presets = args.preset or list(PRESETS)
    fusions = args.fusion or list(FUSIONS)
    for name in presets:
        if name not in PRESETS:
            raise ValueError(f"unknown preset {name!r}; choose from {sorted(PRESETS)}")
    for name in fusions:
        if name not in FUSIONS:
            raise ValueError(f"unknown fusion {name!r}; choose from {list(FUSIONS)}")
    torch.set_num_threads(1)
    result: dict[str, dict[str, dict[str, int]]] = {}
    columns = ["encoder", "latent", "actor", "critic", "total_trained", "actor_weights"]
    print(f"{'preset':<7} {'fusion':<7} " + " ".join(f"{c:>14}" for c in columns))
    for p in presets:
        result[p] = {}
        for f in fusions:
            c = counts(p, f)
            result[p][f] = c
            print(f"{p:<7} {f:<7} " + " ".join(f"{c[k]:>14,}" for k in columns))
    if args.json:
        print(json.dumps(result))
    return 0
