"""`vtt router`: a Zenoh router in this process, from a zenohd JSON5 config file.

    vtt router                                             # plain TCP on tcp/0.0.0.0:7447
    vtt router --listen tcp/127.0.0.1:7447                 # loopback only
    vtt router --config deploy/zenohd/router.json5         # what zenohd -c would read
    vtt router --config deploy/zenohd/router-tls.json5 \\
               --set 'transport/link/tls/root_ca_certificate="/certs/ca.pem"'

The config file is zenohd's own format (zenoh 1.x JSON5: `listen`, `connect`, `scouting`,
`transport.link.tls` for TLS and mutual TLS, `access_control` for per-role rules), read by
the same Rust code through the eclipse-zenoh package, so a file that works here works with
`zenohd -c FILE` of the same zenoh version, and the other way round. The mode is always
"router". `--listen`/`--connect` replace the file's endpoints, `--set KEY=JSON5` sets any
other field. Without `--config`, multicast scouting is off (every service is pointed at the
router with `--connect`). One line on stderr says the router is up; SIGINT/SIGTERM close it,
exit 0.

This is the one router entry point of the project: `vtt bench system`, the tests, the
containers (deploy/compose.yaml, deploy/k8s/) all run it.
"""

from __future__ import annotations

import argparse

from services.errors import UserError, zenoh_message

COMMAND = ("router",)
HELP = "run a Zenoh router (zenohd's JSON5 config: TLS, mutual TLS, access control)"

DEFAULT_LISTEN = "tcp/0.0.0.0:7447"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default=None, metavar="FILE",
                   help="zenohd JSON5 config, e.g. deploy/zenohd/router-tls.json5 "
                        "(default: built-in defaults, multicast scouting off)")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="endpoint to listen on, replaces the config's (repeatable; default: "
                        f"the config's, else {DEFAULT_LISTEN})")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="another router to connect to, replaces the config's (repeatable)")
    p.add_argument("--set", dest="settings", action="append", default=[], metavar="KEY=JSON5",
                   help="set a config field, KEY a /-separated path, e.g. "
                        "'transport/link/tls/listen_certificate=\"/tls/cert.pem\"' (repeatable)")
    p.add_argument("--log", default="warn",
                   help="zenoh log level (error, warn, info, debug; RUST_LOG overrides it)")
    p.add_argument("--duration", type=float, default=None,
                   help="stop after this many seconds (default: run until signalled)")


def router_config(config_file: str | None = None, listen: list[str] | None = None,
                  connect: list[str] | None = None, settings: list[str] | None = None):
    """The zenoh.Config of a router: the file (or defaults), mode router, the overrides."""
    import json

    import zenoh

    if config_file:
        zc = zenoh.Config.from_file(config_file)
    else:
        zc = zenoh.Config()
        zc.insert_json5("scouting/multicast/enabled", "false")
        if not listen:
            listen = [DEFAULT_LISTEN]
    zc.insert_json5("mode", json.dumps("router"))
    if listen:
        zc.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        zc.insert_json5("connect/endpoints", json.dumps(list(connect)))
    for item in settings or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip("/"):
            raise ValueError(f"--set {item!r} must look like KEY=JSON5, e.g. "
                             "'listen/endpoints=[\"tcp/0.0.0.0:7447\"]'")
        zc.insert_json5(key.strip("/"), value)
    return zc


def describe(zc) -> str:
    """`listen=... tls=on mtls=on acl=on` of a router config, for the startup line."""
    import json

    def get(key):
        try:
            return json.loads(zc.get_json(key))
        except Exception:
            return None

    listen = get("listen/endpoints") or []
    if isinstance(listen, dict):  # per-mode endpoints: {router: [...], peer: [...]}
        listen = listen.get("router") or []
    tls = get("transport/link/tls") or {}
    acl = get("access_control") or {}
    on = {True: "on", False: "off"}
    return (f"listen={','.join(listen) or '-'} tls={on[bool(tls.get('listen_certificate'))]} "
            f"mtls={on[bool(tls.get('enable_mtls'))]} acl={on[bool(acl.get('enabled'))]}")


def serve(zc, stop, announce: bool = True) -> None:
    """Open a router session with `zc` and keep it until `stop` (a threading.Event) is set."""
    import sys

    import zenoh

    session = zenoh.open(zc)
    try:
        if announce:
            print(f"vtt router: up zid={session.info.zid()} {describe(zc)}", file=sys.stderr,
                  flush=True)
        # in slices: a SIGTERM the kernel hands to one of Zenoh's threads only marks the
        # handler as due, and Python runs it once the main thread wakes
        while not stop.wait(0.2):
            pass
    finally:
        session.close()


def run(args: argparse.Namespace) -> int:

    import zenoh

    from services.builder import install_stop_signals

    zenoh.init_log_from_env_or(args.log)
    try:
        zc = router_config(args.config, args.listen, args.connect, args.settings)
    except (ValueError, OSError, zenoh.ZError) as exc:
        raise UserError(f"bad config: {zenoh_message(exc)}") from exc
    stop = install_stop_signals()
    if args.duration is not None:
        import threading

        timer = threading.Timer(args.duration, stop.set)
        timer.daemon = True
        timer.start()
    try:
        serve(zc, stop)
    except zenoh.ZError as exc:  # a port in use, a certificate that does not load, ...
        raise UserError(zenoh_message(exc)) from exc
    return 0
