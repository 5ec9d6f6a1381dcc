"""`exoconsole run`: run a protocol on a rig headless, archive it, print where the archive is.

    exoconsole run --rig sim --protocol suit-study --participant P03 --participant-number 3 --out sessions/

Every input is checked before anything runs (exit 2); a rig fault or a write
failure while running ends the session with the rig safe and the archive
closed (exit 1).
"""
from __future__ import annotations

import argparse
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

SIM_CHUNK_S = 1.0  # unpaced sim: simulated time per samples() call; larger batches cost less per sample (measured best)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run a protocol on a rig and archive the session",
                       description="Run a protocol on the simulated or the real rig and archive the session to MCAP.")  # fmt: skip
    p.add_argument("--rig", choices=("sim", "serial"), default="sim", help="the simulated rig or the real one (default sim)")
    p.add_argument("--port", help="serial port of the real rig, e.g. /dev/ttyACM0 (with --rig serial)")
    p.add_argument("--protocol", required=True, help="a protocol name (see `exoconsole protocols list`) or a .toml path")
    p.add_argument("--protocol-dir", action="append", default=[], type=Path, help="also look for protocols here")
    p.add_argument("--participant", required=True, help="pseudonymous participant code, e.g. P03 (never a name)")
    p.add_argument("--participant-number", type=int, help="participant number (drives the condition order)")
    p.add_argument("--condition", help="run only this condition (unpowered, DF, DFF, IF; several comma-separated)")
    p.add_argument("--assistance", type=float, help="fraction of full gravity support, 0-1 (default: the protocol's, else 0.75)")
    p.add_argument("--seed", type=int, help="randomisation seed (default: from the protocol and participant)")
    p.add_argument("--realtime", action="store_true", help="pace the run to the wall clock (rests counted down)")
    p.add_argument("--resume", type=Path, metavar="FILE", help="continue the session of this archive from its first unfinished trial")
    p.add_argument("--out", required=True, type=Path, help="folder for the archive")
    p.add_argument("--sex", choices=("male", "female"), default="male")
    p.add_argument("--age", type=float, dest="age_years", help="age in years")
    p.add_argument("--height-m", type=float, default=1.75, help="body height, m (default 1.75)")
    p.add_argument("--mass-kg", type=float, default=70.0, help="body mass, kg (default 70)")
    p.add_argument("--a-m", type=float, default=0.12, help="shoulder centre to cable-guide tip, m (default 0.12)")
    p.add_argument("--b-m", type=float, default=0.20, help="shoulder centre to tether point, m (default 0.20)")
    p.add_argument("--phi-deg", type=float, default=20.0, help="vertical to guide-tip line, deg (default 20)")
    p.set_defaults(func=_run)


def _bad(message: str) -> int:
    print(f"exoconsole run: {message}", file=sys.stderr)
    return 2


def _check_out_dir(out: Path) -> str | None:
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        return f"--out {out}: cannot create the folder ({e.strerror or e})"
    if not out.is_dir():
        return f"--out {out}: not a folder"
    try:
        with tempfile.NamedTemporaryFile(dir=out, prefix=".exoconsole-write-test-"):
            pass
    except OSError as e:
        return f"--out {out}: the folder is not writable ({e.strerror or e})"
    return None


def _prepare(args: argparse.Namespace) -> tuple[Any, Any, Any] | int:
    """Everything that can be checked before the rig moves: (expanded, participant, rig factory) or exit 2."""
    from protocols import ProtocolError, load_protocol

    from console.session import ParticipantInfo
    from rig.config import ConfigError

    if args.assistance is not None and not 0.0 <= args.assistance <= 1.0:
        return _bad(f"--assistance {args.assistance:g}: accepted 0 to 1 (a fraction of full gravity support, e.g. 0.75)")
    if args.rig == "serial" and not args.port:
        return _bad("--rig serial needs --port DEV (see `exoconsole ports`)")
    try:
        participant = ParticipantInfo(
            id=args.participant, number=args.participant_number, sex=args.sex, age_years=args.age_years,
            height_m=args.height_m, body_mass_kg=args.mass_kg, a_m=args.a_m, b_m=args.b_m, phi_deg=args.phi_deg,
        )  # fmt: skip
    except ConfigError as e:
        return _bad("; ".join(e.problems))
    try:
        protocol = load_protocol(args.protocol, search_dirs=args.protocol_dir)
        conditions = [c.strip() for c in args.condition.split(",") if c.strip()] if args.condition else None
        expanded = protocol.expand(participant_number=args.participant_number, seed=args.seed, conditions=conditions)
    except ProtocolError as e:
        problems = getattr(e, "problems", None) or [str(e)]
        return _bad("\n  ".join(["protocol problem:" if len(problems) == 1 else "protocol problems:", *problems]))
    problem = _check_out_dir(args.out)
    if problem:
        return _bad(problem)
    if args.resume is not None and not args.resume.is_file():
        return _bad(f"--resume {args.resume}: no such archive")
    return expanded, participant, protocol


def _make_rig(args: argparse.Namespace, seed: int) -> Any:
    if args.rig == "sim":
        from sim import SimRig

        return SimRig(seed=seed, realtime=args.realtime, chunk_s=0.05 if args.realtime else SIM_CHUNK_S)
    from rig.serial_rig import SerialRig  # the serial driver loads pyserial; only when asked for

    return SerialRig(args.port)


class _Progress:
    """A one-line progress bar on stderr (only on a terminal)."""

    def __init__(self, session: Any, total_s: float):
        self.session = session
        self.total_s = max(total_s, 1e-9)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._lock = threading.Lock()
        session.subscribe(self.on_event)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        sys.stderr.write("\r" + " " * 100 + "\r")
        sys.stderr.flush()

    def on_event(self, ev: dict[str, Any]) -> None:
        if ev["type"] in ("trial_start", "rest_start", "session_end"):
            self.draw()

    def _loop(self) -> None:
        self.draw()
        while not self._stop.wait(0.25):
            self.draw()

    def draw(self) -> None:
        with self._lock:
            s = self.session
            trial = s.current_trial
            left = s.time_left_s
            frac = min(1.0, max(0.0, 1.0 - left / self.total_s))
            width = 28
            bar = "#" * int(frac * width) + "-" * (width - int(frac * width))
            what = "" if trial is None else f"trial {trial.index + 1}/{len(s.trials)} {trial.kind} {trial.condition or ''}"
            if s.state.value == "resting":
                what += f" rest {s.rest_remaining_s:4.0f} s"
            m, sec = divmod(int(left), 60)
            sys.stderr.write(f"\r[{bar}] {frac * 100:3.0f}%  {what:<34.34} left {m:3d}:{sec:02d} ")
            sys.stderr.flush()


def _run(args: argparse.Namespace) -> int:
    prepared = _prepare(args)
    if isinstance(prepared, int):
        return prepared
    expanded, participant, protocol = prepared

    from analysis.archive import ArchiveError
    from console.session import ActionNotAllowed, Session, SessionState
    from rig.config import ConfigError

    try:
        rig = _make_rig(args, seed=int(expanded.seed if args.seed is None else args.seed))
    except Exception as e:  # a missing device or driver is bad input: nothing ran
        return _bad(f"cannot set up the {args.rig} rig: {e}")
    try:
        assistance = args.assistance if args.assistance is not None else float(getattr(protocol, "assistance", 0.75))
        session = Session(expanded, rig, participant, args.out, realtime=args.realtime, assistance=assistance,
                          resume_from=args.resume, auto_accept_calibration=True,
                          auto_resume_after_link_loss=True)  # fmt: skip
    except (ConfigError, ArchiveError, ValueError) as e:
        problems = getattr(e, "problems", None) or [str(e)]
        return _bad("; ".join(problems))

    statuses: dict[str, int] = {}

    def count(ev: dict[str, Any]) -> None:
        if ev["type"] == "trial_end":
            statuses[ev["detail"].get("status", "?")] = statuses.get(ev["detail"].get("status", "?"), 0) + 1

    session.subscribe(count)

    interrupted = {"n": 0}

    def on_signal(signum: int, frame: Any) -> None:
        interrupted["n"] += 1
        try:
            session.abort("cli")
        except ActionNotAllowed:
            session.estop("cli")

    old_int = signal.signal(signal.SIGINT, on_signal)
    old_term = signal.signal(signal.SIGTERM, on_signal)
    progress = _Progress(session, session.time_left_s) if sys.stderr.isatty() else None
    t0 = time.perf_counter()
    try:
        if progress:
            progress.start()
        state = session.run()
    except Exception as e:  # a bug: the session closed the archive and made the rig safe on the way out
        print(f"exoconsole run: internal error {type(e).__name__}: {e}; the archive {session.archive_path} was closed",
              file=sys.stderr)  # fmt: skip
        return 1
    finally:
        if progress:
            progress.stop()
        signal.signal(signal.SIGINT, old_int)
        signal.signal(signal.SIGTERM, old_term)
    wall_s = time.perf_counter() - t0

    path = session.archive_path
    if path is not None:
        print(path)
    run_s = session.rig_time_s
    size_mb = path.stat().st_size / 1e6 if path is not None and path.exists() else 0.0
    counts = ", ".join(f"{n} {k}" for k, n in sorted(statuses.items())) or "no trials"
    print(
        f"{participant.id} {protocol.name} part {session.part}: {state.value}; trials {counts}; "
        f"{run_s:.0f} s of rig time in {wall_s:.1f} s ({run_s / max(wall_s, 1e-9):.0f}x real time); archive {size_mb:.1f} MB"
    )
    if state is SessionState.finished:
        return 0
    if state is SessionState.aborted:
        print("exoconsole run: aborted; the archive is closed and complete up to the abort "
              f"(continue with --resume {path})", file=sys.stderr)  # fmt: skip
        return 130 if interrupted["n"] else 1
    print(f"exoconsole run: {session.error or 'the session failed'}; the rig was made safe and the archive "
          f"closed{f' (continue with --resume {path})' if path else ''}", file=sys.stderr)  # fmt: skip
    return 1

