"""The `exoconsole` command line: one subcommand per module in `console.commands`.

Each command module defines `register(subparsers)`, which adds its parser and
sets `func` to a callable taking the parsed arguments and returning the exit
code. Exit codes: 0 success, 1 a failure while running (rig fault, I/O), 2 bad
input (nothing was run). Errors are printed as messages, never tracebacks.
"""
from __future__ import annotations

import argparse
import importlib
import sys

# The order here is the order of `exoconsole --help`.
COMMAND_MODULES = ("protocols", "run", "archive", "export", "analyze", "study", "serve", "ports", "emulate")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse's default exits 2 too; keep the message short
        self.print_usage(sys.stderr)
        print(f"exoconsole: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="exoconsole", description="Experiment console for a cable-driven shoulder exosuit.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in COMMAND_MODULES:
        importlib.import_module(f"console.commands.{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("exoconsole: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    sys.exit(main())
