"""`exoconsole serve`: the participant view and the operator dashboard, on one rig."""
from __future__ import annotations

import argparse
import signal
import socket
import sys
import threading
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "serve",
        help="start the participant view and the operator dashboard in the browser",
        description="Start the participant view and the operator dashboard (two browser pages) on the "
        "simulated rig or the serial rig. Sessions are run from the dashboard and archived under --out.",
    )
    p.add_argument("--rig", choices=("sim", "serial"), default="sim", help="simulated rig (default) or the real one on --port")
    p.add_argument("--port", dest="device", metavar="DEVICE", help="serial device of the real rig (see `exoconsole ports`)")
    p.add_argument("--participant-port", type=int, default=8080, metavar="N", help="port of the participant view (default 8080)")
    p.add_argument("--operator-port", type=int, default=8081, metavar="N", help="port of the operator dashboard (default 8081)")
    p.add_argument("--host", default="127.0.0.1", metavar="ADDR",
                   help="address both pages are served on (default 127.0.0.1; any other address requires the "
                   "access token printed at start before the dashboard shows controls)")
    p.add_argument("--out", type=Path, default=Path("sessions"), metavar="DIR", help="folder for session archives (default ./sessions)")
    p.set_defaults(func=_run)


def _bad_input(args: argparse.Namespace) -> str | None:
    for name in ("participant_port", "operator_port"):
        v = getattr(args, name)
        if not 0 <= v <= 65535:
            return f"--{name.replace('_', '-')} {v}: accepted 0 to 65535 (0 = any free port)"
    if args.participant_port == args.operator_port and args.participant_port != 0:
        return f"--participant-port and --operator-port are both {args.operator_port}: the two pages need two ports"
    if args.rig == "serial" and not args.device:
        return "--rig serial needs --port DEVICE (list the candidates with `exoconsole ports`)"
    if args.rig == "sim" and args.device:
        return "--port DEVICE applies only with --rig serial"
    if args.out.exists() and not args.out.is_dir():
        return f"--out {args.out}: exists and is not a folder"
    try:
        socket.getaddrinfo(args.host, None)
    except socket.gaierror:
        return f"--host {args.host}: not an address of this machine (try 127.0.0.1 or 0.0.0.0)"
    return None


def _url_host(host: str) -> str:
    if host in ("0.0.0.0", "::", ""):
        return socket.gethostname()
    return f"[{host}]" if ":" in host else host


def _run(args: argparse.Namespace) -> int:
    problem = _bad_input(args)
    if problem:
        print(f"exoconsole serve: {problem}", file=sys.stderr)
        return 2
    from console.server import Console, ServeConfig

    config = ServeConfig(rig=args.rig, serial_port=args.device, host=args.host,
                         participant_port=args.participant_port, operator_port=args.operator_port, out_dir=args.out)
    try:
        console = Console(config)
    except (ImportError, OSError) as e:
        print(f"exoconsole serve: could not start: {e}", file=sys.stderr)
        return 1
    console.start()
    h = _url_host(args.host)
    print(f"participant view:   http://{h}:{console.participant_view.get_port()}/", flush=True)
    print(f"operator dashboard: http://{h}:{console.dashboard.get_port()}/", flush=True)
    if console.token:
        print(f"access token for the dashboard (bound to {args.host}): {console.token}", flush=True)
    print(f"rig: {args.rig}{' on ' + args.device if args.device else ''}; archives go to {args.out.resolve()}", flush=True)
    print("press Ctrl-C to stop", flush=True)

    done = threading.Event()

    def _stop(signum: int, frame: object) -> None:
        done.set()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    while not done.wait(0.5):
        pass
    print("stopping: a running session is aborted and its archive closed", flush=True)
    console.stop()
    return 0
