"""`vtt actor`: step E envs of one task, act with the learner's weights, publish StepChunks."""

from __future__ import annotations

import argparse
import json

from services.builder import (
    CHUNK_STEPS,
    identifier,
    non_negative_float,
    non_negative_int,
    positive_float,
    positive_int,
)
from services.errors import UserError

TAKES_CONFIG = True  # --config FILE.toml (services/commands/command_file.py)
COMMAND = ("actor",)
HELP = "run an actor: E envs (sim, or the real robot), batched policy, chunks to the replay"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from services.builder import add_agent_arguments, add_zenoh_arguments

    add_zenoh_arguments(p)
    p.add_argument("--actor-id", type=identifier, default="actor-0",
                   help="unique per actor ([A-Za-z0-9_-])")
    p.add_argument("--task", default="reach",
                   choices=("reach", "pushing", "picking", "door", "peg_insertion"))
    p.add_argument("--num-envs", type=positive_int, default=1, help="envs stepped by this actor")
    p.add_argument("--env-workers", action=argparse.BooleanOptionalAction, default=True,
                   help="step each sim env in a worker process (default; PyBullet holds the "
                        "GIL, so in-process envs stall the actor's other threads)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--seed-stream", type=non_negative_int, default=0,
                   help="0: envs seeded seed*1000+i; N > 0: seeds drawn from (seed, N), so "
                        "that a restarted actor (same --seed) does not replay its scenes")
    p.add_argument("--env", default="sim", choices=("sim", "robot"))
    p.add_argument("--robot-config", default=None, help="robot JSON config (--env robot)")
    add_agent_arguments(p)
    p.add_argument("--max-episode-steps", type=positive_int, default=None,
                   help="sim episode length (default: the task's, 200)")
    p.add_argument("--chunk-steps", type=positive_int, default=CHUNK_STEPS,
                   help="K steps per StepChunk")
    p.add_argument("--outbox", type=positive_int, default=64,
                   help="unacked chunks before stepping pauses")
    p.add_argument("--resend-after", type=positive_float, default=3.0,
                   help="seconds before a resend")
    p.add_argument("--random-steps", type=non_negative_int, default=0,
                   help="random actions for this many steps (also until weights arrive)")
    p.add_argument("--deterministic", action="store_true", help="act with the policy mean")
    p.add_argument("--threads", type=positive_int, default=1, help="torch threads for inference")
    p.add_argument("--max-steps", type=non_negative_int, default=None,
                   help="stop after this many env steps")
    p.add_argument("--duration", type=positive_float, default=None,
                   help="stop after this many seconds")
    p.add_argument("--drain", type=non_negative_float, default=10.0,
                   help="at exit, wait this long for outstanding acks")
    p.add_argument("--ack-silence", type=positive_float, default=30.0,
                   help="warn when chunks wait this many seconds with no ack from a replay")
    p.add_argument("--progress-every", type=non_negative_float, default=10.0,
                   help="seconds between progress lines on stderr (0: none)")
    p.add_argument("--json", action="store_true", help="end with a JSON summary line")
    p.add_argument("--weights-key", default=None, metavar="FILE",
                   help="the run's weights key (vtt weights-key new FILE; the learner's): load "
                        "only weights signed with it")
    p.add_argument("--insecure", action="store_true",
                   help="let a robot actor load weights that are neither signed (--weights-key) "
                        "nor sent over TLS links")
    p.add_argument("--guard", default=None, metavar="off|FILE",
                   help="the vision-touch guard (docs/ROBOT.md): off, or a `vtt guard "
                        "calibrate` file to arm it with (default: the robot config's guard "
                        "section with --env robot, not armed for sim envs)")
    p.add_argument("--record", default=None, metavar="DIR",
                   help="record demonstrations into DIR instead of acting for a replay "
                        "(services/data/demos.py's format; vtt demos record for the sim)")
    p.add_argument("--record-episodes", type=positive_int, default=20,
                   help="episodes to record with --record")
    p.add_argument("--record-policy", default="scripted", choices=("scripted", "random"),
                   help="the env's scripted controller (the robot's pusher), or random")
    from vtt.envs import add_env_set_argument

    add_env_set_argument(p)


def config(args: argparse.Namespace):
    """The ActorConfig these arguments describe (`argv` gives them back)."""
    from services.actor.config import ActorConfig
    from vtt.envs import parse_env_sets

    try:
        env_overrides = parse_env_sets(args.task, args.env_sets)
        if args.max_episode_steps is not None:
            env_overrides["max_episode_steps"] = args.max_episode_steps
        if args.env == "robot":
            from services.robot import load_robot_config

            if not args.robot_config:
                raise UserError("--env robot needs --robot-config FILE.json (topics, "
                                "namespace, limits; e.g. deploy/robot/franka_pushing.json)")
            load_robot_config(args.robot_config)
        return ActorConfig(
            run=args.run, actor_id=args.actor_id, task=args.task, num_envs=args.num_envs,
            seed=args.seed, seed_stream=args.seed_stream, chunk_steps=args.chunk_steps,
            outbox_capacity=args.outbox, resend_after_s=args.resend_after,
            ack_silence_s=args.ack_silence, random_steps=args.random_steps,
            explore=not args.deterministic, env=args.env, robot_config=args.robot_config,
            env_overrides=env_overrides, env_workers=args.env_workers,
            weights_key=args.weights_key, insecure=args.insecure, guard=args.guard)
    except ValueError as exc:
        raise UserError(str(exc)) from exc


def argv(cfg, agent: list[str], connect: list[str], threads: int = 1,
         progress_every_s: float = 10.0, summary_json: bool = False) -> list[str]:
    """`vtt actor`'s arguments for `cfg` (an ActorConfig) with the agent flags `agent`
    (--fusion, --preset, --set: the learner's): the inverse of `config` for the fields this
    command exposes."""
    from services.builder import repeated
    from vtt.envs import format_env_sets

    out = ["actor", "--run", cfg.run, *repeated("--connect", connect),
           "--task", cfg.task, *agent, "--actor-id", cfg.actor_id,
           "--num-envs", str(cfg.num_envs), "--seed", str(cfg.seed),
           "--seed-stream", str(cfg.seed_stream), "--chunk-steps", str(cfg.chunk_steps),
           "--outbox", str(cfg.outbox_capacity),
           "--resend-after", repr(float(cfg.resend_after_s)),
           "--ack-silence", repr(float(cfg.ack_silence_s)),
           "--random-steps", str(cfg.random_steps), "--env", cfg.env,
           "--env-workers" if cfg.env_workers else "--no-env-workers",
           "--threads", str(threads), "--progress-every", repr(float(progress_every_s)),
           *repeated("--env-set", format_env_sets(cfg.env_overrides))]
    if cfg.robot_config:
        out += ["--robot-config", cfg.robot_config]
    if cfg.weights_key:
        out += ["--weights-key", cfg.weights_key]
    if cfg.insecure:
        out.append("--insecure")
    if not cfg.explore:
        out.append("--deterministic")
    if cfg.guard is not None:
        out += ["--guard", cfg.guard]
    if summary_json:
        out.append("--json")
    return out


def check_weights_trust(cfg, zcfg) -> str:
    """How this actor knows its weights are the learner's: "signed" (a weights key), "tls"
    (every link authenticated; the router's ACL lets only the learner serve weights) or
    "none". A robot actor refuses "none" (one line) unless `cfg.insecure`; a sim actor warns."""
    import logging

    from proto.signing import WeightsKeyError, load_key
    from services.transport import links_authenticated

    if cfg.weights_key:
        try:
            load_key(cfg.weights_key)
        except WeightsKeyError as exc:
            raise UserError(str(exc)) from exc
        return "signed"
    if links_authenticated(zcfg):
        return "tls"
    what = ("anyone who reaches the router can make it act on their weights: give "
            "--weights-key FILE (the learner's), or connect over TLS "
            "(--zenoh-config deploy/zenohd/client-tls.json5, the router's ACL)")
    if cfg.env == "robot" and not cfg.insecure:
        raise UserError(f"robot actor refused: {what}; or --insecure")
    if cfg.env == "robot":
        logging.getLogger("services.actor").warning("robot actor --insecure: %s", what)
    else:
        logging.getLogger("services.actor").warning("weights unsigned over plain links: %s", what)
    return "none"


def record(args: argparse.Namespace) -> int:
    """`--record DIR`: the actor's envs (one) step the scripted or random policy into a
    demonstration set; nothing goes to a replay. The robot env connects as the actor would."""

    from services.actor.actor import make_envs
    from services.builder import zenoh_config
    from services.data.demos import DemoError, record_episodes, report_recording
    from services.role import RoleProcess

    cfg = config(args)
    if cfg.num_envs != 1:
        raise UserError("--record steps one env: give --num-envs 1")
    from dataclasses import replace

    cfg = replace(cfg, env_workers=False)  # the scripted controllers read the simulator
    source = ({"env": "robot", "robot_config": cfg.robot_config} if cfg.env == "robot"
              else {"env": "sim"})
    with RoleProcess("actor", zenoh_config(args)) as proc:
        (env,) = make_envs(cfg, proc.session)
        proc.closes(env.close)
        task = getattr(env, "task", cfg.task)
        try:
            manifest = record_episodes(env, task, args.record_episodes, args.record,
                                       args.record_policy, cfg.seed, cfg.env_overrides,
                                       cfg.chunk_steps, source=source, stop=proc.stop)
        except DemoError as exc:
            raise UserError(str(exc)) from exc
    report_recording(manifest, args.record, args.json)
    return 0


def run(args: argparse.Namespace) -> int:
    import sys
    import threading
    import time

    if args.record:
        return record(args)

    from services.actor.actor import Actor
    from services.builder import agent_config, parse_overrides, set_torch_threads, zenoh_config
    from services.progress import Rate, actor_line
    from services.role import RoleProcess

    set_torch_threads(args.threads)
    cfg = config(args)
    check_weights_trust(cfg, zenoh_config(args))
    agent_cfg = agent_config(args.preset, args.fusion, args.task,
                             overrides=parse_overrides(args.overrides))
    from services.actor.actor import guard_config
    from vtt.guard import check_fusion

    try:
        guard = guard_config(cfg)
        if guard is not None and guard.active:
            check_fusion(agent_cfg.fusion.name)
    except ValueError as exc:
        raise UserError(str(exc)) from exc
    with RoleProcess("actor", zenoh_config(args)) as proc:
        if args.duration is not None:
            timer = threading.Timer(args.duration, proc.stop.set)
            timer.daemon = True
            timer.start()
        actor = Actor(proc.session, cfg, agent_cfg, metrics=proc.metrics)
        proc.closes(lambda: actor.close(drain_s=args.drain))
        actor.start()
        t0, rate = time.monotonic(), Rate()
        proc.serve(args.metrics_port, args.metrics_addr,
                   f"actor ready run={cfg.run} id={cfg.actor_id} task={cfg.task} "
                   f"envs={cfg.num_envs}",
                   lambda: actor_line(t0, actor, rate), args.progress_every)
        actor.run(proc.stop, max_steps=args.max_steps)
    summary = actor.summary()
    print(f"actor done: {summary}", file=sys.stderr, flush=True)
    if args.json:
        print(json.dumps(summary), flush=True)
    return 0
