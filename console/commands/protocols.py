"""`exoconsole protocols`: list, show and check protocol files.

    exoconsole protocols [list] [--protocol-dir DIR]...
    exoconsole protocols show NAME|PATH [--participant N] [--seed S] [--condition C]... [--json]
    exoconsole protocols check PATH|NAME|DIR...

User protocols: a path works wherever a NAME does; `--protocol-dir DIR`
(repeatable) and the environment variable EXOCONSOLE_PROTOCOLS (os.pathsep-
separated) add directories searched before the built-ins.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from protocols import ExpandedProtocol, ProtocolError, Trial, list_protocols, load_protocol

# Trial params shown in the human-readable table, in this order, with their units.
_SHOWN_PARAMS = (
    ("target_deg", "deg"), ("amplitude_n", "N"), ("peak_n", "N"), ("frequency_hz", "Hz"),
    ("peak_speed_deg_s", "deg/s"), ("rate_n_s", "N/s"), ("speed_m_s", "m/s"), ("low_deg", "deg"),
    ("high_deg", "deg"), ("offset_deg", "deg"), ("amplitude_deg", "deg"), ("cycles", "cycles"), ("cue", ""),
)


def add_protocol_dir_argument(parser: argparse.ArgumentParser, dest: str = "protocol_dirs") -> None:
    """`--protocol-dir DIR` (repeatable), for every command that takes a protocol NAME."""
    parser.add_argument("--protocol-dir", dest=dest, action="append", type=Path, default=[], metavar="DIR",
                        help="also search DIR for protocol files (before the built-ins; repeatable)")


def protocol_dirs(args: argparse.Namespace) -> list[Path]:
    """The `--protocol-dir` directories given anywhere on the command line."""
    return list(getattr(args, "protocol_dirs", []) or []) + list(getattr(args, "protocol_dirs_sub", []) or [])


def protocol_dir_problems(args: argparse.Namespace) -> list[str]:
    """A `--protocol-dir` that is not a directory is a typo to report, not to skip silently."""
    return [f"--protocol-dir: not a directory (got {str(d)!r}; accepted an existing directory of .toml files)"
            for d in protocol_dirs(args) if not d.is_dir()]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("protocols", help="list, show and check protocol files",
                       description="List the built-in and user protocols, show one expanded, or check files.")
    add_protocol_dir_argument(p)
    p.set_defaults(func=_list)
    actions = p.add_subparsers(dest="protocols_action", metavar="[ACTION]", parser_class=type(p))

    listing = actions.add_parser("list", help="list the protocols (the same as no ACTION)",
                                 description="List the built-in and user protocols.")
    add_protocol_dir_argument(listing, "protocol_dirs_sub")
    listing.set_defaults(func=_list)

    show = actions.add_parser("show", help="print the expanded trial list of a protocol",
                              description="Expand a protocol for one participant or seed and print its trials.")
    show.add_argument("protocol", metavar="NAME|PATH", help="a protocol name or a .toml file")
    show.add_argument("--participant", type=int, metavar="N",
                      help="participant number (sets the Latin-square row; also the seed unless --seed)")
    show.add_argument("--seed", type=int, metavar="S", help="seed for shuffles and random orders")
    show.add_argument("--condition", action="append", metavar="C", dest="conditions",
                      help="run only these conditions, in this order (repeatable): unpowered, DF, DFF, IF")
    show.add_argument("--json", action="store_true", help="print JSON (format in the README)")
    add_protocol_dir_argument(show, "protocol_dirs_sub")
    show.set_defaults(func=_show)

    check = actions.add_parser("check", help="validate protocol files (exit 0 valid, 2 not)",
                               description="Validate protocol files; report every problem of every file.")
    check.add_argument("paths", nargs="+", metavar="PATH", help="a .toml file, a directory of them, or a NAME")
    add_protocol_dir_argument(check, "protocol_dirs_sub")
    check.set_defaults(func=_check)


def format_duration(seconds: float) -> str:
    """'45.0 s', '13 min 40 s', '1 h 02 min'."""
    if seconds < 60:
        return f"{seconds:.1f} s"
    if seconds < 3600:
        return f"{int(seconds // 60)} min {int(round(seconds % 60)):02d} s"
    return f"{int(seconds // 3600)} h {int(round(seconds % 3600 / 60)):02d} min"


def _report(problems: list[str], what: str) -> int:
    for line in problems:
        print(line, file=sys.stderr)
    n = len(problems)
    print(f"exoconsole protocols {what}: {n} problem{'s' if n != 1 else ''}; nothing was run", file=sys.stderr)
    return 2


def _list(args: argparse.Namespace) -> int:
    if protocol_dir_problems(args):
        return _report(protocol_dir_problems(args), "list")
    entries = list_protocols(protocol_dirs(args))
    rows = [("NAME", "KIND", "TRIALS", "DURATION", "SOURCE")]
    for e in entries:
        if e.problems:
            rows.append((e.name, "-", "-", "INVALID", f"{e.source} (see `exoconsole protocols check`)"))
        else:
            rows.append((e.name, e.kind, str(e.n_trials), format_duration(e.total_duration_s), e.source))
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    for r in rows:
        print("  ".join(c.ljust(w) if i != 2 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths + [0]))).rstrip())
    return 0


def _trial_summary(t: Trial) -> str:
    parts = []
    for key, unit in _SHOWN_PARAMS:
        if key in t.params:
            v = t.params[key]
            parts.append(f"{key}={v}" if isinstance(v, str) else f"{key}={v:g}")
    return " ".join(parts)


def _print_expanded(e: ExpandedProtocol) -> None:
    p = e.protocol
    print(f"{p.name}: {p.description}")
    print(f"  kind {p.kind}, end effector {p.end_effector}, source {p.source_path or '(text)'}")
    who = f"participant {e.participant_number}, " if e.participant_number is not None else ""
    print(f"  {who}seed {e.seed}; condition order: {', '.join(e.condition_order) or '(none)'}")
    print(f"  {len(e.trials)} trials, {format_duration(e.total_duration_s)}")
    header = f"{'#':>4}  {'START':>8}  {'DUR s':>6}  {'ANALYSED':>8}  {'CONDITION':<9}  {'BLOCK':<14}  {'KIND':<22}  REFERENCE"
    print(header)
    for t in e.trials:
        m, s = divmod(t.start_s, 60)
        cond = t.condition or "-"
        ctrl = f" [{t.controller}]" if t.controller else ""
        print(f"{t.index:>4}  {int(m):>4}:{s:04.1f}  {t.duration_s:>6.1f}  {t.analysed_from_s:>7.1f}s  {cond:<9}  "
              f"{t.block:<14}  {t.kind + ctrl:<22}  {t.reference}: {_trial_summary(t)}")


def _show(args: argparse.Namespace) -> int:
    if protocol_dir_problems(args):
        return _report(protocol_dir_problems(args), "show")
    try:
        protocol = load_protocol(args.protocol, protocol_dirs(args))
        expanded = protocol.expand(participant_number=args.participant, seed=args.seed, conditions=args.conditions)
    except ProtocolError as e:
        return _report(e.problems, "show")
    if args.json:
        json.dump(expanded.to_json(), sys.stdout, indent=2)
        print()
    else:
        _print_expanded(expanded)
    return 0


def _check(args: argparse.Namespace) -> int:
    problems: list[str] = protocol_dir_problems(args)
    targets: list[str] = []
    for raw in args.paths:
        path = Path(raw)
        if path.is_dir():
            found = sorted(path.glob("*.toml"))
            if not found:
                problems.append(f"{path}: no .toml files in this directory (got {raw!r}; accepted a .toml file or a directory of them)")
            targets += [str(f) for f in found]
        else:
            targets.append(raw)
    for target in targets:
        try:
            e = load_protocol(target, protocol_dirs(args)).expand(seed=0)
        except ProtocolError as err:
            problems += err.problems
            continue
        print(f"{target}: ok ({len(e.trials)} trials, {format_duration(e.total_duration_s)})")
    if problems:
        return _report(problems, "check")
    return 0
