"""`vtt fake-robot`: the pushing sim behind the real robot's ROS 2 topics, over Zenoh."""

from __future__ import annotations

import argparse
import sys

from services.errors import UserError
from services.launch import exit_watchdog

COMMAND = ("fake-robot",)
HELP = "run the pushing sim as a fake ROS 2 robot over Zenoh (rehearse and test the robot path)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                        help="Zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7450 (repeatable)")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                        help="Zenoh endpoint to connect to (repeatable)")
    parser.add_argument("--mode", default=None, choices=["peer", "client"],
                        help="Zenoh mode (default: client when --connect is given, else peer)")
    parser.add_argument("--config", default=None,
                        help="robot config JSON (topics, namespace, reset_key, goal); default: built-in")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first sim episode")
    parser.add_argument("--image-size", type=int, default=84, help="rendered camera size, pixels")
    parser.add_argument("--encoding", default="rgb8", choices=["rgb8", "bgr8"])
    parser.add_argument("--rate", type=float, default=30.0, help="republish rate when idle, Hz")
    parser.add_argument("--wrench-offset", default=None,
                        help="6 comma-separated numbers added to the wrench (sensor bias)")
    parser.add_argument("--drop", action="append", default=[], metavar="TOPIC",
                        help="never publish this topic (fault injection; repeatable)")
    parser.add_argument("--stall", action="append", default=[], metavar="TOPIC",
                        help="stop publishing this topic after --stall-after steps (repeatable)")
    parser.add_argument("--stall-after", type=int, default=3)
    parser.add_argument("--fault", default=None,
                        help="sensor fault from --fault-start on (vtt/faults.py): frozen, swapped, "
                             "occluded, drift, dropout, delayed, camera_offset")
    parser.add_argument("--fault-start", type=int, default=20,
                        help="episode step at which --fault starts")
    parser.add_argument("--fault-level", type=float, default=None,
                        help="the fault's size (patch fraction, N/step, steps, metres)")
    parser.add_argument("--sim-set", dest="sim_sets", action="append", default=[],
                        metavar="KEY=VALUE",
                        help="an option of the pushing sim behind the fake (as --env-set), e.g. "
                             "randomize=false or block_mass=45,55 (repeatable)")


def run(args: argparse.Namespace) -> int:
    import signal

    from services.builder import zenoh_mode
    from services.robot import load_robot_config
    from services.robot.fake import DEFAULT_WRENCH_OFFSET, FakeRobot, FakeRobotOptions
    from services.transport import ZenohConfig, open_session

    try:
        cfg, zenoh_section = (load_robot_config(args.config) if args.config
                              else load_robot_config({}))
    except ValueError as exc:
        raise UserError(str(exc)) from exc
    offset = DEFAULT_WRENCH_OFFSET
    if args.wrench_offset:
        try:
            offset = tuple(float(v) for v in args.wrench_offset.split(","))
        except ValueError:
            offset = ()
        if len(offset) != 6:
            raise UserError("--wrench-offset needs 6 comma-separated numbers, got "
                            f"{args.wrench_offset!r}")
    opts = FakeRobotOptions(seed=args.seed, image_size=args.image_size, encoding=args.encoding,
                            rate_hz=args.rate, wrench_offset=offset, drop=args.drop,
                            stall=args.stall, stall_after=args.stall_after, fault=args.fault,
                            fault_start=args.fault_start, fault_level=args.fault_level)
    from vtt.envs import parse_env_sets
    from vtt.faults import check_fault

    try:
        check_fault(args.fault, args.fault_start, args.fault_level)
        opts.sim_overrides = parse_env_sets("pushing", args.sim_sets)
    except ValueError as exc:
        raise UserError(str(exc)) from exc
    try:
        zcfg = ZenohConfig(**zenoh_section)
    except TypeError as exc:
        raise UserError(f"bad 'zenoh' section in robot config {args.config}: {exc}") from exc
    if args.listen or args.connect:
        zcfg.listen, zcfg.connect = list(args.listen), list(args.connect)
    zcfg.mode = args.mode or zenoh_mode(zenoh_section.get("mode"), zcfg.connect, zcfg.listen)
    session = open_session(zcfg)
    robot = FakeRobot(session, cfg, opts)
    signal.signal(signal.SIGTERM, lambda *_: robot.stop())
    signal.signal(signal.SIGINT, lambda *_: robot.stop())

    class _Ready:
        def set(self) -> None:
            print(f"fake-robot ready: listen={zcfg.listen} connect={zcfg.connect} "
                  f"namespace={cfg.namespace!r} reset_key={cfg.reset_key!r}", flush=True)

    try:
        robot.serve(ready=_Ready())
    finally:
        robot.close()
        session.close()
        exit_watchdog.arm()
    print(f"fake-robot stopped after {robot.targets_received} targets", file=sys.stderr)
    return 0
