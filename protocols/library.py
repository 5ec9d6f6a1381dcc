"""Finding protocols: by name in the search directories and the built-ins, or by path."""
from __future__ import annotations

import difflib
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from protocols.schema import Protocol, ProtocolError, parse_protocol

BUILTIN_DIR = Path(__file__).resolve().parent / "builtin"
ENV_VAR = "EXOCONSOLE_PROTOCOLS"


@dataclass(frozen=True)
class ProtocolEntry:
    """One line of the protocol list. `problems` is non-empty for a file that does not load."""

    name: str
    kind: str
    n_trials: int
    total_duration_s: float
    source: str
    problems: tuple[str, ...] = ()


def search_path(search_dirs: Sequence[Path] = ()) -> list[Path]:
    """Where names are looked up, in order: `search_dirs`, then `$EXOCONSOLE_PROTOCOLS`, then the built-ins."""
    env = [Path(p) for p in os.environ.get(ENV_VAR, "").split(os.pathsep) if p]
    return [Path(d) for d in search_dirs] + env + [BUILTIN_DIR]


def is_path(name_or_path: str) -> bool:
    return "/" in name_or_path or os.sep in name_or_path or name_or_path.endswith(".toml")


def load_file(path: Path) -> Protocol:
    """Load one protocol file; the protocol's name is the file name without `.toml`."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        reason = e.strerror if isinstance(e, OSError) and e.strerror else str(e)
        raise ProtocolError([f"{path}: cannot read the file: {reason}"]) from None
    return parse_protocol(text, path.stem, path)


def load_protocol(name_or_path: str, search_dirs: Sequence[Path] = ()) -> Protocol:
    """A protocol by NAME (searched as in `search_path`) or by PATH (contains '/' or ends '.toml')."""
    if is_path(name_or_path):
        return load_file(Path(name_or_path))
    dirs = search_path(search_dirs)
    for d in dirs:
        candidate = d / f"{name_or_path}.toml"
        if candidate.is_file():
            return load_file(candidate)
    known = sorted({p.stem for d in dirs if d.is_dir() for p in d.glob("*.toml")})
    close = difflib.get_close_matches(name_or_path, known, n=1, cutoff=0.6)
    hint = f", did you mean {close[0]!r}?" if close else ""
    raise ProtocolError([f"{name_or_path}: no such protocol{hint} (got {name_or_path!r}; accepted "
                         f"{', '.join(known)}, or a path to a .toml file)"])


def list_protocols(search_dirs: Sequence[Path] = ()) -> list[ProtocolEntry]:
    """Every protocol a NAME can reach (the first file of each name in search order)."""
    entries: dict[str, ProtocolEntry] = {}
    for d in search_path(search_dirs):
        if not d.is_dir():
            continue
        for path in sorted(d.glob("*.toml")):
            if path.stem in entries:
                continue
            source = "built-in" if d == BUILTIN_DIR else str(path)
            try:
                protocol = load_file(path)
                expanded = protocol.expand(seed=protocol.seed or 0)
            except ProtocolError as e:
                entries[path.stem] = ProtocolEntry(path.stem, "?", 0, 0.0, source, tuple(e.problems))
                continue
            entries[path.stem] = ProtocolEntry(protocol.name, protocol.kind, len(expanded.trials),
                                               expanded.total_duration_s, source)
    return list(entries.values())
