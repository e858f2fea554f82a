"""`vtt weights-key new FILE`: make the key a learner signs its weights with and its actors
check them by (proto/signing.py); give the same file to `vtt learner --weights-key` and every
`vtt actor --weights-key` of the run (`vtt up` makes its own in the run folder)."""

from __future__ import annotations

import argparse

from services.errors import UserError

COMMAND = ("weights-key", "new")
HELP = "write a new random weights key (owner-readable only) for signed weights"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="where to write the key (must not exist)")
    p.add_argument("--if-missing", action="store_true",
                   help="a valid key already in FILE is kept (exit 0): for a deployment that "
                        "makes its key on first start (deploy/compose.yaml)")


def run(args: argparse.Namespace) -> int:
    import sys
    from pathlib import Path

    from proto.signing import WeightsKeyError, load_key, new_key_file

    if args.if_missing and Path(args.file).exists():
        try:
            load_key(args.file)
        except WeightsKeyError as exc:
            raise UserError(f"{exc}; it is not replaced (remove it to make a new one)") from exc
        print(f"weights key {args.file} exists: kept", file=sys.stderr)
        return 0
    try:
        path = new_key_file(args.file)
    except (WeightsKeyError, OSError) as exc:
        raise UserError(str(exc)) from exc
    print(f"weights key written to {path} (mode 0600): give it to the learner and every "
          f"actor with --weights-key {path}", file=sys.stderr)
    return 0
