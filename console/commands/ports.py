"""`exoconsole ports`: the serial ports this machine has, to find the rig's."""
from __future__ import annotations

import argparse
import json

from serial.tools import list_ports


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("ports", help="list serial ports (device, VID:PID, description) to find the rig",
                       description="List serial ports with USB VID:PID and description. "
                                   "Use the device path with `exoconsole run/serve --rig serial --port PATH`.")  # fmt: skip
    p.add_argument("--json", action="store_true", help="print a JSON list instead of a table")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    ports = []
    for info in sorted(list_ports.comports(), key=lambda i: i.device):
        vid_pid = f"{info.vid:04x}:{info.pid:04x}" if info.vid is not None and info.pid is not None else "-"
        ports.append({"device": info.device, "vid_pid": vid_pid, "description": info.description or "-",
                      "serial_number": info.serial_number or ""})  # fmt: skip
    if args.json:
        print(json.dumps(ports, indent=1))
        return 0
    if not ports:
        print("no serial ports found (an emulated rig: `exoconsole emulate` prints its path)")
        return 0
    width = max(len(p["device"]) for p in ports)
    print(f"{'DEVICE':<{width}}  VID:PID    DESCRIPTION")
    for p in ports:
        print(f"{p['device']:<{width}}  {p['vid_pid']:<9}  {p['description']}")
    return 0
