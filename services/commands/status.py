"""`vtt status`: ask a running distributed run what state it is in.

Queries every `vtt/<run>/control/status/**` queryable (the replay, the learner and each
actor answer with their counters, proto `Status`) and the actors' liveliness tokens, then
prints one paragraph per role, or the raw fields as one JSON line with `--json`.
"""

from __future__ import annotations

import argparse

from services.builder import add_zenoh_arguments, positive_float

COMMAND = ("status",)
HELP = "print a running run's state: replay size and limiter, actors, learner phase and eval"


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_zenoh_arguments(p, metrics=False)
    p.add_argument("--timeout", type=positive_float, default=5.0,
                   help="seconds to wait for the answers")
    p.add_argument("--json", action="store_true", help="one JSON line: every role's fields")


def _n(value) -> str:
    return f"{value:,}" if isinstance(value, int) and not isinstance(value, bool) else str(value)


def describe(run: str, answers: dict, alive: list[str]) -> list[str]:
    """Human lines for `answers` {(role, id): fields} and the live actor ids."""
    lines = [f"run {run}"]
    replays = {i: f for (r, i), f in answers.items() if r == "replay"}
    for rid, f in sorted(replays.items()):
        held = ", inserts held" if f.get("inserts_blocked") else ""
        lines.append(f"replay {rid}: {_n(f.get('steps'))} steps ({_n(f.get('steps_inserted'))} "
                     f"inserted), {_n(f.get('episodes'))} episodes, limiter "
                     f"{_n(f.get('limiter_samples'))} samples / {_n(f.get('limiter_inserts'))} "
                     f"inserts{held}, {_n(f.get('batches_served'))} batches served, newest "
                     f"policy v{f.get('max_policy_version')}")
    if not replays:
        lines.append("replay: no answer")
    learner = answers.get(("learner", "learner"))
    if learner is None:
        lines.append("learner: no answer")
    else:
        f = learner
        text = (f"learner: phase {f.get('phase')}, step {_n(f.get('updates'))} "
                f"({_n(f.get('iterations'))} iterations), weights v{f.get('weights_version')}, "
                f"env steps {_n(f.get('env_steps'))}")
        if "last_eval.success_rate" in f:
            text += (f", last eval {f['last_eval.success_rate']:.2f} success (return "
                     f"{f['last_eval.mean_return']:.1f})")
        if "best_eval.success_rate" in f:
            text += (f", best {f['best_eval.success_rate']:.2f} at "
                     f"{_n(f.get('best_eval.env_steps'))} env steps")
        lines.append(text)
    actors = {i: f for (r, i), f in answers.items() if r == "actor"}
    lines.append(f"actors: {len(alive)} alive" + (f" ({', '.join(sorted(alive))})" if alive
                                                  else ""))
    for aid, f in sorted(actors.items()):
        success = (f", success20 {f['success_mean20']:.2f}" if "success_mean20" in f else "")
        lines.append(f"  {aid}: {_n(f.get('env_steps'))} steps, {_n(f.get('episodes'))} "
                     f"episodes, policy v{f.get('policy_version')} (lag {f.get('policy_lag')}), "
                     f"outbox {f.get('outbox')}{success}")
    return lines


def run(args: argparse.Namespace) -> int:
    import json

    from proto import keys
    from proto.messages import Status
    from services.builder import zenoh_config
    from services.errors import UserError
    from services.transport import open_session

    session = open_session(zenoh_config(args))
    try:
        answers: dict[tuple[str, str], dict] = {}
        for reply in session.get(keys.status_every_role(args.run), timeout=args.timeout):
            if reply.ok is None:
                continue
            st = Status.decode(reply.ok.payload.to_bytes(), run=args.run)
            answers[(st.role, st.id)] = st.fields
        alive = sorted(keys.parse(str(r.ok.key_expr)).id
                       for r in session.liveliness().get(keys.alive_all(args.run, "actor"),
                                                          timeout=args.timeout)
                       if r.ok is not None)
    finally:
        session.close()
    if not answers and not alive:
        raise UserError(f"nothing of run {args.run!r} answered within {args.timeout:g} s "
                        f"(connect={args.connect or 'peer scouting off'}; is --run right?)")
    if args.json:
        print(json.dumps({"run": args.run, "actors_alive": alive,
                          "roles": {f"{r}/{i}": f for (r, i), f in sorted(answers.items())}}))
    else:
        print("\n".join(describe(args.run, answers, alive)))
    return 0
