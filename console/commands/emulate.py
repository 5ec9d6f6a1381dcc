"""`exoconsole emulate`: an emulated rig on a pseudo-terminal, with the simulated
plant behind it, so `--rig serial --port PATH` works without hardware."""
from __future__ import annotations

import argparse
import os
import signal
import sys
import threading

from rig.wire import PROTOCOL_VERSION


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("emulate", help="serve an emulated rig on a pseudo-terminal (prints its path first)",
                       description="Serve an emulated rig device on a pseudo-terminal until interrupted. "
                                   "The first line printed is the device path. Signals: SIGUSR1 pulls the cable "
                                   "for --unplug-s seconds, SIGUSR2 resets the device.")  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated plant and participant (default 0)")
    p.add_argument("--corrupt-fraction", type=float, default=0.0, metavar="F",
                   help="fraction of the bytes the device sends that are corrupted, 0 to below 1 (default 0)")
    p.add_argument("--corrupt-host-fraction", type=float, default=0.0, metavar="F",
                   help="fraction of the bytes the device receives that are corrupted (default 0)")
    p.add_argument("--protocol-version", default="%d.%d" % PROTOCOL_VERSION, metavar="MAJOR.MINOR",
                   help="protocol version the device claims (to try a mismatch; default %(default)s)")
    p.add_argument("--unplug-s", type=float, default=2.0, help="how long SIGUSR1 pulls the cable (default 2 s)")
    p.set_defaults(func=_run)


def _parse_version(text: str) -> tuple[int, int] | None:
    major, dot, minor = text.partition(".")
    if not dot or not major.isdigit() or not minor.isdigit() or int(major) > 255 or int(minor) > 255:
        return None
    return int(major), int(minor)


def _run(args: argparse.Namespace) -> int:
    version = _parse_version(args.protocol_version)
    if version is None:
        print(f"exoconsole emulate: --protocol-version {args.protocol_version!r}: accepted MAJOR.MINOR, "
              "each 0 to 255 (e.g. 1.0)", file=sys.stderr)  # fmt: skip
        return 2
    for flag, value in (("--corrupt-fraction", args.corrupt_fraction), ("--corrupt-host-fraction", args.corrupt_host_fraction)):
        if not 0.0 <= value < 1.0:
            print(f"exoconsole emulate: {flag} {value!r}: accepted 0 to below 1", file=sys.stderr)
            return 2
    if args.unplug_s <= 0:
        print(f"exoconsole emulate: --unplug-s {args.unplug_s!r}: accepted a positive number of seconds", file=sys.stderr)
        return 2
    from sim.emulator import EmulatedDevice

    device = EmulatedDevice(args.seed, corrupt_fraction=args.corrupt_fraction,
                            corrupt_host_fraction=args.corrupt_host_fraction, protocol_version=version)
    stop = threading.Event()

    def unplug_for_a_while(*_: object) -> None:
        def run() -> None:
            device.unplug()
            print(f"cable pulled for {args.unplug_s:g} s", flush=True)
            if not stop.wait(args.unplug_s):
                device.replug()
                print(f"cable back in: {device.path} -> {device.pty_path}", flush=True)
        threading.Thread(target=run, daemon=True).start()

    def reset(*_: object) -> None:
        device.reset()
        print("device reset", flush=True)

    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGUSR1, unplug_for_a_while)
    signal.signal(signal.SIGUSR2, reset)
    device.start()
    try:
        print(f"emulated rig on {device.path} (pty {device.pty_path}); protocol {version[0]}.{version[1]}, seed {args.seed}",
              flush=True)  # fmt: skip
        print(f"open it with: exoconsole serve --rig serial --port {device.path}", flush=True)
        print(f"Ctrl-C stops; kill -USR1 {os.getpid()} pulls the cable, kill -USR2 {os.getpid()} resets the device",
              flush=True)  # fmt: skip
        while not stop.wait(0.5):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        stop.set()
        device.stop()
        c = device.counters
        print(f"served: frames in {c['frames_in']}, out {c['frames_out']}, telemetry dropped {c['telemetry_dropped']}, "
              f"watchdog trips {c['watchdog_trips']}, resets {c['resets']}, longest gap between host frames {c['host_gap_max_ms']} ms", flush=True)  # fmt: skip
    return 0
