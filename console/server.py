"""The browser console: both viser servers, one session thread, the rig.

`Console` is the one owner of the running session. The operator dashboard asks
it to start a session and forwards run-control actions to the session (whose
own state machine says what applies now); the participant view only reads it.
A session gets a fresh rig each time it starts (`make_rig`), opened and closed
by the session thread, so a finished or aborted run never leaves a rig behind.
"""
from __future__ import annotations

import ipaddress
import secrets
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rig.interface import Rig

LOOPBACK_NAMES = ("localhost",)


def is_loopback(host: str) -> bool:
    """True when a bind address is reachable only from this machine."""
    if host in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class ServeConfig:
    """How `exoconsole serve` was asked to run."""

    rig: str = "sim"  # "sim" | "serial"
    serial_port: str | None = None
    host: str = "127.0.0.1"
    participant_port: int = 8080
    operator_port: int = 8081
    out_dir: Path = Path("sessions")
    sim_seed: int = 0


def make_rig_factory(config: ServeConfig) -> Callable[[int], Rig]:
    """A function making a fresh rig for a session (argument: the session's seed)."""
    if config.rig == "sim":
        def sim_rig(seed: int) -> Rig:
            from sim import SimRig

            return SimRig(seed=config.sim_seed + seed, realtime=True)

        return sim_rig
    if config.rig == "serial":
        def serial_rig(seed: int) -> Rig:
            from rig.serial_rig import SerialRig

            return SerialRig(config.serial_port)

        return serial_rig
    raise ValueError(f"--rig {config.rig!r}: accepted sim or serial")


class Console:
    """One process's console: the session (at most one at a time) and both views."""

    def __init__(self, config: ServeConfig, make_rig: Callable[[int], Rig] | None = None) -> None:
        from console.dashboard import Dashboard
        from console.participant_view import ParticipantView

        self.config = config
        self.make_rig = make_rig or make_rig_factory(config)
        self._lock = threading.Lock()
        self._session: Any = None
        self._rig: Rig | None = None
        self._thread: threading.Thread | None = None
        self.last_error: str = ""
        self.sessions_started = 0
        self.token: str | None = None if is_loopback(config.host) else secrets.token_urlsafe(9)
        self.participant_view = ParticipantView(lambda: self._session, host=config.host, port=config.participant_port)
        self.dashboard = Dashboard(self, host=config.host, port=config.operator_port, token=self.token)

    # --- read side -------------------------------------------------------------------------
    @property
    def session(self) -> Any:
        return self._session

    @property
    def rig(self) -> Rig | None:
        return self._rig

    def session_running(self) -> bool:
        t = self._thread
        return t is not None and t.is_alive()

    # --- actions -----------------------------------------------------------------------------
    def start_session(self, expanded: Any, participant: Any, *, assistance: float,
                      gains: dict[str, Any] | None) -> Any:
        """Start a session in its own thread; raises RuntimeError if one is running."""
        from console.session import Session

        with self._lock:
            if self.session_running():
                raise RuntimeError("a session is already running; abort it or let it finish first")
            rig = self.make_rig(int(expanded.seed))
            out_dir = Path(self.config.out_dir)
            out_dir.mkdir(parents=True, exist_ok=True)
            session = Session(expanded, rig, participant, out_dir, realtime=True, assistance=assistance,
                              gains=gains or None, auto_accept_calibration=False)
            self._rig, self._session, self.last_error = rig, session, ""
            self._thread = threading.Thread(target=self._run, args=(session, rig), name="session", daemon=True)
            self.sessions_started += 1
            self._thread.start()
            return session

    def _run(self, session: Any, rig: Rig) -> None:
        try:
            session.run()
        except Exception as e:  # shown on the dashboard; the archive keeps what was recorded
            self.last_error = f"{type(e).__name__}: {e}"
            traceback.print_exc()
        finally:
            try:
                rig.close()
            except Exception as e:
                self.last_error = self.last_error or f"closing the rig: {e}"

    def estop(self, source: str) -> str:
        """Emergency stop: through the session when there is one, else straight to the rig."""
        session, rig = self._session, self._rig
        if session is not None and self.session_running():
            session.estop(source)
            return "emergency stop sent to the session"
        if rig is not None:
            try:
                rig.estop()
            except Exception as e:
                return f"emergency stop: the rig said {e}"
            return "emergency stop sent to the rig"
        return "no session is running: the motor is not armed"

    def start(self) -> None:
        self.participant_view.start()
        self.dashboard.start()

    def stop(self, timeout_s: float = 10.0) -> None:
        """Abort a running session (the archive is closed by it), then stop both servers."""
        session = self._session
        if session is not None and self.session_running():
            try:
                session.abort("console shutdown")
            except Exception:
                session.estop("console shutdown")
            if self._thread is not None:
                self._thread.join(timeout=timeout_s)
        self.dashboard.stop()
        self.participant_view.stop()


def wait_forever(console: Console, poll_s: float = 0.5) -> None:
    while True:
        time.sleep(poll_s)
