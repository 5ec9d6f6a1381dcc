"""Export a session archive to tables for other tools: CSV per channel, or one MATLAB file.

Column names carry their units (`angle_deg`, `force_n`, `cable_speed_m_s`, `t_s`);
`t_s` is seconds on the rig clock from the session start (`t0_us` in the
session metadata), `t_us` the rig clock itself.

    telemetry.csv  reference.csv  events.csv  config.csv  metadata.json
    <archive>.mat  (structs telemetry, reference, events, config, metadata)
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from analysis.archive import Archive


class ExportError(Exception):
    """The export cannot be written; the message says where and why."""


def _t0_us(arc: Archive) -> int:
    try:
        return int(arc.metadata.get("session", {}).get("t0_us", "0") or 0)
    except ValueError:
        return 0


def tables(arc: Archive) -> dict[str, dict[str, np.ndarray]]:
    """Every channel as columns (numeric arrays, or object arrays of text)."""
    t0 = _t0_us(arc)
    out: dict[str, dict[str, np.ndarray]] = {}
    for name, cols in (("telemetry", arc.telemetry), ("reference", arc.reference)):
        t = cols["t_us"]
        out[name] = {"t_s": (t - t0) / 1e6, **cols}
    ev_t = np.array([e.get("t_us", 0) for e in arc.events], dtype=np.int64)
    out["events"] = {
        "t_s": (ev_t - t0) / 1e6,
        "t_us": ev_t,
        "type": np.array([str(e.get("type", "")) for e in arc.events], dtype=object),
        "trial_index": np.array([int(e.get("trial_index", -1)) for e in arc.events], dtype=np.int64),
        "source": np.array([str(e.get("source", "")) for e in arc.events], dtype=object),
        "detail_json": np.array([json.dumps(e.get("detail", {}), separators=(",", ":")) for e in arc.events], dtype=object),
    }
    cf_t = np.array([c.get("t_us", 0) for c in arc.configs], dtype=np.int64)
    out["config"] = {
        "t_s": (cf_t - t0) / 1e6,
        "t_us": cf_t,
        "reason": np.array([str(c.get("reason", "")) for c in arc.configs], dtype=object),
        "config_json": np.array([json.dumps(c.get("config", {}), separators=(",", ":")) for c in arc.configs], dtype=object),
    }
    return out


def _csv_field(text: str) -> str:
    if any(ch in text for ch in ',"\n\r'):
        return '"' + text.replace('"', '""') + '"'
    return text


def write_csv(table: dict[str, np.ndarray], path: Path) -> None:
    names = list(table)
    n = len(next(iter(table.values()))) if table else 0
    parts: list[Any] = []
    fmts: list[str] = []
    for k in names:
        col = table[k]
        if col.dtype == object:
            parts.append([_csv_field(str(x)) for x in col])
            fmts.append("%s")
        elif np.issubdtype(col.dtype, np.integer):
            parts.append(col.tolist())
            fmts.append("%d")
        else:
            # 10 significant digits keep every sensor's resolution; NaN (no value) is an empty cell.
            parts.append(["" if x != x else "%.10g" % x for x in col.tolist()])
            fmts.append("%s")
    with open(path, "w", newline="") as f:
        f.write(",".join(names) + "\n")
        if n:
            row_fmt = ",".join(fmts)
            step = 20000
            for a in range(0, n, step):
                rows = zip(*(p[a : a + step] for p in parts))
                f.write("\n".join(row_fmt % r for r in rows) + "\n")


def export_csv(arc: Archive, out_dir: Path, *, overwrite: bool = False) -> list[Path]:
    """One CSV per channel (`telemetry.csv`, ...) and `metadata.json`, in out_dir."""
    out_dir = Path(out_dir)
    t = tables(arc)
    targets = [out_dir / f"{name}.csv" for name in t] + [out_dir / "metadata.json"]
    _check_targets(targets, out_dir, overwrite)
    for name, table in t.items():
        write_csv(table, out_dir / f"{name}.csv")
    (out_dir / "metadata.json").write_text(json.dumps(
        {"source": arc.path.name, "complete": arc.complete, "note": arc.note, "metadata": arc.metadata}, indent=1))  # fmt: skip
    return targets


def export_mat(arc: Archive, out_dir: Path, *, overwrite: bool = False) -> list[Path]:
    """One MATLAB file `<archive stem>.mat` holding a struct per channel and the metadata."""
    import scipy.io

    out_dir = Path(out_dir)
    target = out_dir / f"{arc.path.stem}.mat"
    _check_targets([target], out_dir, overwrite)
    # Text columns (object arrays) become cell arrays of char in MATLAB.
    data: dict[str, Any] = {name: dict(cols) for name, cols in tables(arc).items()}
    # MATLAB field names must be identifiers: metadata keys already are.
    data["metadata"] = {rec: dict(fields) for rec, fields in arc.metadata.items()}
    data["archive"] = {"file": arc.path.name, "complete": int(arc.complete), "note": arc.note}
    scipy.io.savemat(target, data, long_field_names=True, do_compression=True, oned_as="column")
    return [target]


def _check_targets(targets: list[Path], out_dir: Path, overwrite: bool) -> None:
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ExportError(f"--out {out_dir}: cannot create the folder ({e.strerror or e})") from e
    existing = [p.name for p in targets if p.exists()]
    if existing and not overwrite:
        raise ExportError(f"--out {out_dir} already holds {', '.join(existing)}: choose another folder or pass --force")
