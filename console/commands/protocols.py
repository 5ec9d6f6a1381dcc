"""`exoconsole protocols` (not yet built)."""
from __future__ import annotations

import argparse
import sys


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("protocols", help="(not yet available)")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    print("exoconsole protocols: not yet available in this version", file=sys.stderr)
    return 1
