"""One experiment session: an expanded protocol run on one rig for one participant.

`Session.run()` drives the rig trial by trial and writes everything to one MCAP
archive (format: `console/ARCHIVE.md`); operator actions (`pause`, `skip`,
`estop`, ...) may come from any thread and are carried out by the session's own
thread, which is the only one that talks to the rig (except `estop`, which the
`Rig` contract allows from anywhere) and the only one that writes the archive.

Per trial the session
- configures the rig (controller from `trial.controller` or the condition, the
  G/A model, assistance, gains, end effector) when that differs from what runs,
- sends the whole trial's setpoints ahead of time on the rig clock, starting a
  short lead after now, and ends them with a safe hold,
- labels every telemetry sample inside [start, end) of the trial with its index
  (-1 outside trials) and archives it on /telemetry, with the setpoint in force
  on /reference,
- after a calibration sweep fits the six-parameter G/A model and, once
  accepted, uses it for every later trial.

Pausing interrupts a trial (ended as `aborted` with reason `paused`); resuming
repeats it from its start as a new attempt. The last `trial_end` of an index is
its final status.
"""
from __future__ import annotations

import dataclasses
import enum
import json
import math
import operator
import platform
import queue
import re
import threading
import time
import uuid
from collections.abc import Callable, Mapping
from itertools import chain
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np

from console.archive import (
    CONFIG_TOPIC,
    EVENTS_TOPIC,
    REFERENCE_TOPIC,
    TELEMETRY_TOPIC,
    ArchiveWriteError,
    ArchiveWriter,
    new_archive_path,
    REFERENCE_FORMATS,
    TELEMETRY_FORMAT,
)
from rig.config import (
    Anthropometrics,
    CableGeometry,
    ConfigError,
    ControllerGains,
    GAModelConfig,
    RigConfig,
)
from rig.interface import TRIP_FAULTS, Fault, LinkLost, Rig, RigError, Sample, Setpoints

_SAMPLE_ROW = operator.attrgetter(*Sample.FIELDS)
_T, _ANGLE, _FORCE, _FORCE_REF, _CMD_FORCE, _CMD_SPEED, _FAULTS = (
    Sample.FIELDS.index(k)
    for k in ("t_us", "angle_deg", "force_n", "force_ref_n", "command_force_n", "command_speed_m_s", "faults")
)
_FAULTS_OF = operator.attrgetter("faults")
_ID_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,31}$")
CONDITIONS = ("unpowered", "DF", "DFF", "IF")
# Setpoint kind and /reference field per trial reference.
_SETPOINT_KIND = {"angle": "display_angle_deg", "force": "force_n", "position": "angle_deg", "cable_speed": "cable_speed_m_s"}
_REFERENCE_FIELD = {"angle": "angle_deg", "force": "force_n", "position": "angle_deg", "cable_speed": "cable_speed_m_s"}


# The pendulum bench's gravity torque at 90 deg (its weight times arm). DESIGN.md ("The rig")
# says the bench needs about 115 N of cable force from 0 to 90 deg; 11 N m with the default
# cable geometry asks 87-101 N over 30-90 deg. The simulated bench (sim/plant.py) uses the same
# figure, so the estimator matches the plant it assists.
PENDULUM_GRAVITY_TORQUE_NM = 11.0

class ActionNotAllowed(Exception):
    """An operator action that does not apply now; the message says why."""


class SessionState(str, enum.Enum):
    idle = "idle"
    running = "running"
    paused = "paused"
    resting = "resting"
    reviewing_calibration = "reviewing_calibration"
    finished = "finished"
    aborted = "aborted"
    faulted = "faulted"


@dataclass(frozen=True)
class ParticipantInfo:
    """A participant, pseudonymously: an ID code (never a name) and what the G/A model needs.

    a_m, b_m, phi_deg: the cable geometry about the shoulder (see `rig.config.CableGeometry`)."""

    id: str
    number: int | None = None
    sex: str = "male"
    age_years: float | None = None
    height_m: float = 1.75
    body_mass_kg: float = 70.0
    a_m: float = 0.12
    b_m: float = 0.20
    phi_deg: float = 20.0

    def __post_init__(self) -> None:
        p: list[str] = []
        if not isinstance(self.id, str) or not _ID_PATTERN.match(self.id):
            p.append(
                f"participant.id = {self.id!r}: accepted a pseudonymous code such as P03 "
                "(letters, digits, '-' and '_', at most 32 characters; never a name)"
            )
        if self.number is not None and (not isinstance(self.number, int) or isinstance(self.number, bool) or self.number < 1):
            p.append(f"participant.number = {self.number!r}: accepted a whole number from 1")
        if self.sex not in ("male", "female"):
            p.append(f"participant.sex = {self.sex!r}: accepted male or female")

        def check(name: str, value: Any, lo: float, hi: float, unit: str) -> None:
            ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and lo <= value <= hi
            if not ok:
                p.append(f"participant.{name} = {value!r}: accepted {lo:g} to {hi:g} {unit}")

        if self.age_years is not None:
            check("age_years", self.age_years, 1, 120, "years")
        check("height_m", self.height_m, 1.0, 2.5, "m")
        check("body_mass_kg", self.body_mass_kg, 20.0, 250.0, "kg")
        check("a_m", self.a_m, 0.01, 1.0, "m")
        check("b_m", self.b_m, 0.01, 1.0, "m")
        check("phi_deg", self.phi_deg, 0.0, 90.0, "deg")
        if p:
            raise ConfigError(p)

    def anthropometrics(self) -> Anthropometrics:
        return Anthropometrics(body_mass_kg=float(self.body_mass_kg), height_m=float(self.height_m), sex=self.sex)  # type: ignore[arg-type]

    def geometry(self) -> CableGeometry:
        return CableGeometry(a_m=float(self.a_m), b_m=float(self.b_m), phi_rad=math.radians(self.phi_deg))

    def to_metadata(self) -> dict[str, str]:
        return {
            k: ("" if v is None else str(v))
            for k, v in (
                ("id", self.id), ("number", self.number), ("sex", self.sex), ("age_years", self.age_years),
                ("height_m", self.height_m), ("body_mass_kg", self.body_mass_kg), ("a_m", self.a_m),
                ("b_m", self.b_m), ("phi_deg", self.phi_deg),
            )
        }  # fmt: skip

    @classmethod
    def from_metadata(cls, d: Mapping[str, str]) -> ParticipantInfo:
        def num(k: str, cast: Callable[[str], Any] = float) -> Any:
            v = d.get(k, "")
            return cast(v) if v not in ("", "None") else None

        kw: dict[str, Any] = {"id": d.get("id", ""), "number": num("number", int), "sex": d.get("sex") or "male",
                              "age_years": num("age_years")}  # fmt: skip
        for k in ("height_m", "body_mass_kg", "a_m", "b_m", "phi_deg"):
            if num(k) is not None:
                kw[k] = num(k)
        return cls(**kw)


class LiveBuffer:
    """The last `capacity_s` of telemetry for the live views, thread-safe.

    `snapshot(seconds)` returns copies, oldest first: t_s (rig clock), angle_deg,
    angle_ref_deg (NaN when the trial has no angle reference), force_n, force_ref_n,
    command_force_n, command_speed_m_s."""

    COLUMNS = ("t_s", "angle_deg", "angle_ref_deg", "force_n", "force_ref_n", "command_force_n", "command_speed_m_s")

    def __init__(self, capacity_s: float = 60.0, rate_hz: float = 200.0):
        self.capacity = max(16, int(capacity_s * rate_hz))
        self._data = np.full((len(self.COLUMNS), self.capacity), np.nan)
        self._n = 0  # samples ever pushed
        self._lock = threading.Lock()

    def push(self, columns: np.ndarray) -> None:
        """Append samples, `columns` shaped (len(COLUMNS), n)."""
        n = columns.shape[1]
        if n == 0:
            return
        with self._lock:
            if n >= self.capacity:
                columns = columns[:, -self.capacity :]
                self._n += n - self.capacity
                n = self.capacity
            i = self._n % self.capacity
            first = min(n, self.capacity - i)
            self._data[:, i : i + first] = columns[:, :first]
            if first < n:
                self._data[:, : n - first] = columns[:, first:]
            self._n += n

    def snapshot(self, seconds: float | None = None) -> dict[str, np.ndarray]:
        with self._lock:
            n = min(self._n, self.capacity)
            idx = np.arange(self._n - n, self._n) % self.capacity
            data = self._data[:, idx]
        if seconds is not None and data.shape[1]:
            keep = data[0] >= data[0, -1] - seconds
            data = data[:, keep]
        return {k: data[j].copy() for j, k in enumerate(self.COLUMNS)}


@dataclass
class _Window:
    """The trial attempt that owns the samples in [start_us, end_us)."""

    trial: Any
    attempt: int
    start_us: int
    end_us: int
    ref_t_us: np.ndarray | None  # setpoint stamps
    ref_values: np.ndarray | None  # setpoint values (deg, N or m/s)
    ref_field: str | None  # /reference field name, None: the trial has no reference
    angle_ref: bool


class _Stop(Exception):
    """Unwinds the trial loop (abort, fault, write failure); the reason is in the session."""


def _software_versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    def v(name: str) -> str:
        try:
            return version(name)
        except PackageNotFoundError:
            return "unknown"

    return {"exoconsole": v("exoconsole"), "python": platform.python_version(), "numpy": np.__version__, "mcap": v("mcap")}


def ga_model_from_dict(d: Mapping[str, Any]) -> GAModelConfig:
    """A GAModelConfig from its `dataclasses.asdict` form (as archived)."""
    return RigConfig.from_dict({"reference_source": "ga_model", "ga_model": dict(d)}).ga_model  # type: ignore[return-value]


class Session:
    """Runs one expanded protocol on one rig for one participant (see the module docstring).

    `run()` opens the rig, runs every trial (from the first unfinished one when
    resuming), closes the rig and the archive, and returns the final state.
    `error` then holds a message when the state is `faulted`."""

    def __init__(
        self,
        expanded: Any,
        rig: Rig,
        participant: ParticipantInfo,
        out_dir: Path,
        *,
        realtime: bool,
        assistance: float = 0.75,
        gains: dict[str, ControllerGains] | None = None,
        resume_from: Path | None = None,
        auto_accept_calibration: bool = False,
        telemetry_rate_hz: int = 200,
        setpoint_lead_s: float = 0.1,
        archive_opener: Callable[[Path], IO[bytes]] | None = None,
        auto_resume_after_link_loss: bool = False,
        link_wait_s: float = 60.0,
    ):
        if not isinstance(assistance, (int, float)) or not 0.0 <= assistance <= 1.0:
            raise ConfigError([f"assistance = {assistance!r}: accepted 0 to 1 (a fraction of full gravity support)"])
        self.expanded = expanded
        self.protocol = expanded.protocol
        self.rig = rig
        self.participant = participant
        self.out_dir = Path(out_dir)
        self.realtime = bool(realtime)
        self.auto_accept_calibration = bool(auto_accept_calibration)
        # Unattended runs re-run the interrupted trial once the link is back; with an operator
        # the session stays paused until they resume.
        self.auto_resume_after_link_loss = bool(auto_resume_after_link_loss)
        self.link_wait_s = float(link_wait_s)
        self._auto_resume = False
        self.telemetry_rate_hz = int(telemetry_rate_hz)
        self.setpoint_lead_s = float(setpoint_lead_s)
        self._archive_opener = archive_opener
        self._assistance = float(assistance)
        self._gains: dict[str, ControllerGains] = dict(gains or {})
        self.trials: tuple[Any, ...] = tuple(expanded.trials)
        self.seed = int(expanded.seed)
        self.condition_order: tuple[str, ...] = tuple(expanded.condition_order)
        self.expanded_json: dict[str, Any] = expanded.to_json()
        self.session_id = uuid.uuid4().hex
        self.part = 1
        self.resumed_from: Path | None = None
        self.start_trial_index = 0
        self._ga_model: GAModelConfig | None = self._initial_ga_model()
        self._geometric_model = self._ga_model
        self._calibration_accepted = False
        self.calibration: Any = None  # latest GAFit
        self.last_trial_metrics: dict[str, Any] = {}
        if resume_from is not None:
            self._load_resume(Path(resume_from))

        self.live = LiveBuffer(rate_hz=self.telemetry_rate_hz)
        self.archive_path: Path | None = None
        self.error: str | None = None
        self._state = SessionState.idle
        self._state_lock = threading.Lock()
        self._actions: queue.SimpleQueue[tuple[str, Any, str]] = queue.SimpleQueue()
        self._subscribers: list[Callable[[dict[str, Any]], None]] = []
        self._writer: ArchiveWriter | None = None
        self._ids: dict[str, int] = {}
        self._start_ns = 0
        self._t0_us = 0
        self._last_t_us = 0
        self._window: _Window | None = None
        self._current_trial: Any = None
        self._config: RigConfig | None = None
        self._armed = False
        self._rest_end_wall: float | None = None
        self._rest_left_s = 0.0
        self._pending: list[tuple[list[Sample], _Window | None]] = []  # telemetry not yet archived
        self._pend_n = 0
        self._pend_since = time.monotonic()
        self._trial_cols: list[np.ndarray] = []
        self._fault_warned = 0
        self._stop_status: str | None = None
        self._final_status = "completed"
        self._done: set[int] = set()
        self._decision = ""

    # ------------------------------------------------------------------ read-only views
    @property
    def state(self) -> SessionState:
        return self._state

    @property
    def current_trial(self) -> Any:
        return self._current_trial

    @property
    def trial_time_s(self) -> float:
        w = self._window
        return max(0.0, (self._last_t_us - w.start_us) / 1e6) if w else 0.0

    @property
    def rest_remaining_s(self) -> float:
        if self._state is not SessionState.resting:
            return 0.0
        if self._rest_end_wall is None:
            return self._rest_left_s
        return max(0.0, self._rest_end_wall - time.monotonic())

    @property
    def time_left_s(self) -> float:
        """Protocol time left: the rest of this trial and every later unfinished one."""
        cur = self._current_trial
        total = 0.0
        for t in self.trials:
            if t.index in self._done or (cur is not None and t.index < cur.index):
                continue
            if cur is not None and t.index == cur.index:
                total += self.rest_remaining_s if t.kind == "rest" else max(0.0, t.duration_s - self.trial_time_s)
            elif t.kind != "rest" or self.realtime:
                total += t.duration_s
        return total

    @property
    def rig_time_s(self) -> float:
        """Rig time since the session started (this part)."""
        return max(0.0, (self._last_t_us - self._t0_us) / 1e6)

    @property
    def assistance(self) -> float:
        return self._assistance

    def subscribe(self, callback: Callable[[dict[str, Any]], None]) -> None:
        """Call `callback(event)` with each event as it is archived (from the session thread)."""
        self._subscribers.append(callback)

    # ------------------------------------------------------------------ operator actions
    def allowed_actions(self) -> set[str]:
        s = self._state
        tune = {"set_assistance", "set_gains"}
        if s is SessionState.running:
            return {"pause", "skip", "abort", "estop"} | tune
        if s is SessionState.paused:
            return {"resume", "skip", "abort", "estop"} | tune
        if s is SessionState.resting:
            return {"pause", "skip_rest", "skip", "abort", "estop"} | tune
        if s is SessionState.reviewing_calibration:
            fit_ok = bool(getattr(self.calibration, "ok", False))
            return {"redo_calibration", "skip", "abort", "estop"} | ({"accept_calibration"} if fit_ok else set()) | tune
        if s is SessionState.idle:
            return {"estop"} | tune
        return {"estop"}

    def _request(self, action: str, value: Any, source: str) -> None:
        with self._state_lock:
            allowed = self.allowed_actions()
            if action == "accept_calibration" and self._state is SessionState.reviewing_calibration and action not in allowed:
                problems = "; ".join(getattr(self.calibration, "problems", []) or ["no fit"])
                raise ActionNotAllowed(f"the calibration fit failed its checks ({problems}): redo the calibration, "
                                       "or skip to carry on with the geometric model")  # fmt: skip
            if action not in allowed:
                raise ActionNotAllowed(
                    f"{action} is not possible while the session is {self._state.value}; "
                    f"possible now: {', '.join(sorted(allowed)) or 'nothing'}"
                )
            self._actions.put((action, value, source))

    def pause(self, source: str = "operator") -> None:
        self._request("pause", None, source)

    def resume(self, source: str = "operator") -> None:
        self._request("resume", None, source)

    def skip(self, source: str = "operator") -> None:
        self._request("skip", None, source)

    def abort(self, source: str = "operator") -> None:
        self._request("abort", None, source)

    def skip_rest(self, source: str = "operator") -> None:
        self._request("skip_rest", None, source)

    def accept_calibration(self, source: str = "operator") -> None:
        self._request("accept_calibration", None, source)

    def redo_calibration(self, source: str = "operator") -> None:
        self._request("redo_calibration", None, source)

    def estop(self, source: str = "operator") -> None:
        """Always allowed and immediate: the rig is stopped from this thread, the rest follows."""
        try:
            self.rig.estop()
        finally:
            self._actions.put(("estop", None, source))

    def set_assistance(self, value: float, source: str = "operator") -> None:
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not (0.0 <= float(value) <= 1.0):
            raise ActionNotAllowed(f"assistance {value!r} is out of range: accepted 0 to 1 (fraction of full support)")
        self._request("set_assistance", float(value), source)

    def set_gains(self, condition: str, gains: ControllerGains, source: str = "operator") -> None:
        if not isinstance(gains, ControllerGains):
            raise ActionNotAllowed(f"gains for {condition!r} must be a ControllerGains, got {type(gains).__name__}")
        self._request("set_gains", (condition, gains), source)

    # ------------------------------------------------------------------ set-up
    def _initial_ga_model(self) -> GAModelConfig | None:
        ee = self.protocol.end_effector
        if ee == "suit":
            from rig.ga_model import geometric_ga_model

            return geometric_ga_model(self.participant.anthropometrics(), self.participant.geometry())
        if ee == "pendulum":
            return GAModelConfig(kind="geometric", gravity_torque_max_nm=PENDULUM_GRAVITY_TORQUE_NM,
                                 geometry=self.participant.geometry(), anthropometrics=None)  # fmt: skip
        return None

    def _load_resume(self, path: Path) -> None:
        from analysis.archive import read_archive

        prev = read_archive(path)
        pmeta = prev.metadata.get("protocol", {})
        smeta = prev.metadata.get("session", {})
        if pmeta.get("name") != self.protocol.name:
            raise ConfigError([f"--resume {path}: that archive ran protocol {pmeta.get('name')!r}, not {self.protocol.name!r}"])
        prev_id = prev.metadata.get("participant", {}).get("id")
        if prev_id and prev_id != self.participant.id:
            raise ConfigError([f"--resume {path}: that archive belongs to participant {prev_id!r}, not {self.participant.id!r}"])
        if "expanded.json" in prev.attachments:
            self.expanded_json = json.loads(prev.attachments["expanded.json"])
            from protocols import Trial

            self.trials = tuple(Trial.from_json(t) for t in self.expanded_json["trials"])
            self.seed = int(self.expanded_json.get("seed", self.seed))
            self.condition_order = tuple(self.expanded_json.get("condition_order", self.condition_order))
        self.session_id = smeta.get("session_id") or self.session_id
        self.part = int(smeta.get("part", "1") or 1) + 1
        self.resumed_from = path
        first = int(smeta.get("start_trial_index", "0") or 0)
        final: dict[int, str] = {}
        for ev in prev.events:
            if ev.get("type") == "trial_end":
                final[int(ev["trial_index"])] = ev.get("detail", {}).get("status", "")
            if ev.get("type") == "calibration_fit" and ev.get("detail", {}).get("accepted") and ev["detail"].get("ga_model"):
                self._ga_model = ga_model_from_dict(ev["detail"]["ga_model"])
                self._calibration_accepted = True
        done = {i for i in range(first)} | {i for i, s in final.items() if s in ("completed", "skipped")}
        self._done = done
        unfinished = [t.index for t in self.trials if t.index not in done]
        if not unfinished:
            raise ConfigError([f"--resume {path}: every trial of that session is finished already; nothing to resume"])
        self.start_trial_index = unfinished[0]
        if "participant" in prev.metadata:
            try:
                self.participant = ParticipantInfo.from_metadata(prev.metadata["participant"])
            except ConfigError:
                pass
            self._geometric_model = self._initial_ga_model()
            if not self._calibration_accepted:
                self._ga_model = self._geometric_model

    # ------------------------------------------------------------------ events and archive
    def _log_ns(self, t_us: int | np.ndarray) -> Any:
        return self._start_ns + (np.asarray(t_us, dtype=np.int64) - self._t0_us) * 1000

    def _emit(self, type_: str, detail: dict[str, Any] | None = None, *, source: str = "session",
              trial_index: int | None = None, t_us: int | None = None) -> dict[str, Any]:  # fmt: skip
        if trial_index is None:
            trial_index = self._current_trial.index if self._current_trial is not None else -1
        ev = {"t_us": int(self._last_t_us if t_us is None else t_us), "type": type_, "trial_index": int(trial_index),
              "source": source, "detail": detail or {}}  # fmt: skip
        if self._writer is not None and not self._writer.failed:
            self._write_pending()
            self._writer.add_message(self._ids[EVENTS_TOPIC], int(self._log_ns(ev["t_us"])),
                                     json.dumps(ev, default=_json_default).encode())  # fmt: skip
        for cb in list(self._subscribers):
            try:
                cb(ev)
            except Exception:  # a view's bug must not stop the experiment
                pass
        return ev

    def _write_pending(self) -> None:
        """Archive the telemetry read so far (labelled with the window it arrived in), feed the
        live buffer and the trial's columns, and check for faults. Batched: numpy over all."""
        if not self._pending:
            return
        pending, self._pending = self._pending, []
        n, self._pend_n = self._pend_n, 0
        self._pend_since = time.monotonic()
        k = len(Sample.FIELDS)
        arr = np.fromiter(chain.from_iterable(map(_SAMPLE_ROW, chain.from_iterable(b for b, _ in pending))),
                          dtype=np.float64, count=n * k).reshape(n, k)  # fmt: skip
        t_us = arr[:, _T].astype(np.int64)
        labels = np.full(n, -1.0)
        angle_ref = np.full(n, np.nan)
        refs: list[tuple[str, np.ndarray, int, np.ndarray]] = []  # field, t_us, index, values
        # Consecutive batches of one window are handled as one run (numpy per run, not per batch).
        runs: list[tuple[int, int, _Window | None]] = []
        o = 0
        for batch, w in pending:
            if runs and runs[-1][2] is w:
                runs[-1] = (runs[-1][0], o + len(batch), w)
            else:
                runs.append((o, o + len(batch), w))
            o += len(batch)
        for a, b, w in runs:
            if w is None:
                continue
            seg_t = t_us[a:b]
            # Samples arrive in time order: the window is one contiguous slice of the run.
            i0 = a + int(np.searchsorted(seg_t, w.start_us, "left"))
            i1 = a + int(np.searchsorted(seg_t, w.end_us, "left"))
            if i1 <= i0:
                continue
            labels[i0:i1] = w.trial.index
            if w is self._window:
                self._trial_cols.append(arr[i0:i1])
            if w.ref_field is not None and w.ref_t_us is not None and w.ref_values is not None:
                ti = t_us[i0:i1]
                j = np.searchsorted(w.ref_t_us, ti, "right") - 1
                vals = w.ref_values[np.minimum(np.maximum(j, 0), len(w.ref_values) - 1)]
                if w.angle_ref:
                    angle_ref[i0:i1] = vals
                refs.append((w.ref_field, ti, w.trial.index, vals))
        wr = self._writer
        if wr is not None and not wr.failed:
            self._archive_rows(self._ids[TELEMETRY_TOPIC], TELEMETRY_FORMAT, t_us, np.column_stack((arr, labels)))
            for field in {r[0] for r in refs}:
                sel = [r for r in refs if r[0] == field]
                rt = np.concatenate([r[1] for r in sel])
                rows = np.column_stack((rt, np.concatenate([np.full(len(r[1]), float(r[2])) for r in sel]),
                                        np.concatenate([r[3] for r in sel])))  # fmt: skip
                self._archive_rows(self._ids[REFERENCE_TOPIC], REFERENCE_FORMATS[field], rt, rows)
        self.live.push(np.vstack((arr[:, _T] * 1e-6, arr[:, _ANGLE], angle_ref, arr[:, _FORCE], arr[:, _FORCE_REF],
                                  arr[:, _CMD_FORCE], arr[:, _CMD_SPEED])))  # fmt: skip
        faults = arr[:, _FAULTS]
        if faults.any():
            self._check_faults(t_us, faults.astype(np.int64))

    def _archive_rows(self, channel_id: int, fmt: Any, t_us: np.ndarray, rows: np.ndarray) -> None:
        assert self._writer is not None
        payload = fmt.encode(rows)
        if payload is not None:
            self._writer.add_fixed_messages(channel_id, self._log_ns(t_us), payload)
        else:  # a value the fixed format cannot hold (NaN from a sensor, out of range): the general path
            self._writer.add_messages(channel_id, self._log_ns(t_us), fmt.encode_json(rows))

    def _open_archive(self) -> None:
        start_unix = time.time()
        self.out_dir.mkdir(parents=True, exist_ok=True)
        path = new_archive_path(self.out_dir, self.participant.id, self.protocol.name, start_unix, self.part)
        self._writer = ArchiveWriter(path, opener=self._archive_opener)
        self.archive_path = path
        self._ids = self._writer.add_standard_channels()

    def _write_header(self, rig_name: str) -> None:
        w = self._writer
        assert w is not None
        src = self.protocol.source_path
        builtin = src is None or Path(src).resolve().parent == (Path(__file__).resolve().parent.parent / "protocols" / "builtin")
        w.add_metadata("participant", self.participant.to_metadata())
        w.add_metadata("protocol", {
            "name": self.protocol.name, "kind": self.protocol.kind, "end_effector": self.protocol.end_effector,
            "seed": str(self.seed), "condition_order": json.dumps(list(self.condition_order)),
            "source": "builtin" if builtin else str(src),
        })  # fmt: skip
        w.add_metadata("session", {
            "session_id": self.session_id, "part": str(self.part),
            "resumed_from": self.resumed_from.name if self.resumed_from else "",
            "start_unix_ns": str(self._start_ns), "t0_us": str(self._t0_us), "rig": rig_name,
            "assistance": str(self._assistance), "start_trial_index": str(self.start_trial_index),
            "realtime": str(self.realtime).lower(),
        })  # fmt: skip
        w.add_metadata("software", _software_versions())
        w.add_attachment("protocol.toml", "application/toml", self.protocol.source_text.encode(), self._start_ns)
        w.add_attachment("expanded.json", "application/json", json.dumps(self.expanded_json, indent=1).encode(), self._start_ns)
        w.flush()

    # ------------------------------------------------------------------ rig configuration
    def _config_for(self, trial: Any) -> RigConfig:
        controller = trial.controller or trial.condition or "unpowered"
        ga = self._ga_model
        source = "ga_model" if trial.reference == "angle" and ga is not None and controller in CONDITIONS else "setpoint"
        if ga is not None and ga.anthropometrics is None and self.protocol.end_effector == "suit":
            ga = dataclasses.replace(ga, anthropometrics=self.participant.anthropometrics())
        gains = self._gains.get(trial.condition or "") if trial.controller is None else self._gains.get(controller)
        return RigConfig(
            controller=controller, gains=gains, reference_source=source, ga_model=ga,
            assistance=self._assistance, telemetry_rate_hz=self.telemetry_rate_hz,
            end_effector=self.protocol.end_effector,
        )  # fmt: skip

    def _apply_config(self, cfg: RigConfig, reason: str, *, arm: bool = True) -> None:
        old = self._config
        if old != cfg:
            tunable_only = old is not None and dataclasses.replace(old, assistance=cfg.assistance, gains=cfg.gains) == cfg
            if self._armed and not tunable_only:
                self.rig.disarm()
                self._armed = False
            self.rig.configure(cfg)
            self._config = cfg
            if self._writer is not None:
                self._write_pending()
                msg = {"t_us": self._last_t_us, "config": cfg.to_dict(), "reason": reason}
                self._writer.add_message(self._ids[CONFIG_TOPIC], int(self._log_ns(self._last_t_us)),
                                         json.dumps(msg, default=_json_default).encode())  # fmt: skip
        if arm and not self._armed:
            self.rig.arm()
            self._armed = True

    def _disarm(self) -> None:
        if self._armed:
            self.rig.disarm()
            self._armed = False

    # ------------------------------------------------------------------ telemetry
    def _pump(self, timeout_s: float = 0.05) -> None:
        """Read one batch of telemetry, archive it (batched), carry out operator actions."""
        try:
            batch = self.rig.samples(timeout_s)
        except LinkLost as e:
            self._ride_out_link_loss(e)
            return
        if batch:
            self._pending.append((batch, self._window))
            self._pend_n += len(batch)
            self._last_t_us = int(batch[-1].t_us)
            # Paced runs feed the live views at once; unpaced ones batch for speed. Faults never wait.
            if self.realtime or self._pend_n >= 4000 or any(map(_FAULTS_OF, batch)):
                self._write_pending()
        if self._pend_n and time.monotonic() - self._pend_since > 0.2:
            self._write_pending()
        if self._writer is not None and not self._writer.failed:
            self._writer.maybe_flush()
        self._handle_actions()

    def _ride_out_link_loss(self, lost: LinkLost) -> None:
        """The link went: the device has dropped to its safe state on its own (heartbeat
        watchdog). Mark the running trial attempt as aborted, wait for the driver to reconnect
        (the operator may abort meanwhile), then pause the trial for the operator, or, unattended,
        run it again from its start. Gives up (faulted) after `link_wait_s`."""
        self._write_pending()
        self._emit("link_lost", {"message": str(lost)}, source="rig")
        self._armed = False
        before = self._state
        in_trial = self._window is not None
        if in_trial:
            self._end_window("aborted", reason="link_lost")
        self._set_state(SessionState.paused)
        give_up = time.monotonic() + self.link_wait_s
        while True:
            self._handle_actions()
            try:
                batch = self.rig.samples(0.1)
            except LinkLost:
                if time.monotonic() > give_up:
                    self._fail(f"link to the rig lost and not back within {self.link_wait_s:g} s: {lost}")
                time.sleep(0.05)
                continue
            break
        stats = self.rig.link_stats()
        self._emit("link_restored", {"reconnects": stats.reconnects, "report": getattr(self.rig, "reconnect_report", "")},
                   source="rig")  # fmt: skip
        if batch:
            self._pending.append((batch, None))
            self._pend_n += len(batch)
            self._last_t_us = int(batch[-1].t_us)
        if in_trial:
            self._decision = "interrupted"
            self._auto_resume = self.auto_resume_after_link_loss
        else:
            self._set_state(before)

    def _check_faults(self, t_us: np.ndarray, faults: np.ndarray) -> None:
        trips = faults & int(TRIP_FAULTS)
        if trips.any():
            i = int(np.argmax(trips != 0))
            bits = int(faults[i])
            self._emit("fault", {"faults": bits, "names": _fault_names(bits), "trip": True}, source="rig", t_us=int(t_us[i]))
            self._fail(f"rig fault: {', '.join(_fault_names(bits))} at rig time {int(t_us[i]) / 1e6:.3f} s")
        new = int(np.bitwise_or.reduce(faults)) & ~self._fault_warned
        if new:
            # Warnings (saturation, slack cable) once per trial, so flapping bits cannot flood the archive.
            self._fault_warned |= new
            self._emit("fault", {"faults": new, "names": _fault_names(new), "trip": False}, source="rig")

    def _fail(self, message: str) -> None:
        self.error = message
        self._stop_status = "faulted"
        raise _Stop(message)

    # ------------------------------------------------------------------ operator actions (session thread)
    def _handle_actions(self) -> None:
        while True:
            try:
                action, value, source = self._actions.get_nowait()
            except queue.Empty:
                return
            self._do_action(action, value, source)

    def _do_action(self, action: str, value: Any, source: str) -> None:
        if action == "set_assistance":
            self._emit("operator_action", {"action": action, "value": value}, source=source)
            self._assistance = float(value)
            if self._config is not None:
                self._apply_config(dataclasses.replace(self._config, assistance=self._assistance),
                                   f"operator set assistance {value:g}", arm=self._armed)  # fmt: skip
            return
        if action == "set_gains":
            condition, gains = value
            self._emit("operator_action", {"action": action, "value": {"condition": condition, **dataclasses.asdict(gains)}},
                       source=source)  # fmt: skip
            self._gains[condition] = gains
            if self._config is not None and self._config.controller == condition:
                self._apply_config(dataclasses.replace(self._config, gains=gains), f"operator set {condition} gains", arm=self._armed)
            return
        if action == "estop":
            self._emit("estop", {"action": "estop", "value": None}, source=source)
            self._armed = False  # latched on the rig until the next arm()
            self._interrupt("estop", source)
            return
        if action == "abort":
            self._emit("abort", {"action": "abort", "value": None}, source=source)
            self._stop_status = "aborted"
            raise _Stop("aborted")
        if action in ("accept_calibration", "redo_calibration", "skip_rest"):
            self._emit("operator_action", {"action": action, "value": None}, source=source)
            self._decision = action
            return
        if action == "pause":
            self._emit("pause", {"action": "pause", "value": None}, source=source)
            self._interrupt("pause", source)
            return
        if action == "resume":
            self._emit("resume", {"action": "resume", "value": None}, source=source)
            self._decision = "resume"
            return
        if action == "skip":
            self._emit("skip", {"action": "skip", "value": None}, source=source)
            self._decision = "skip"
            return

    def _interrupt(self, why: str, source: str) -> None:
        """Pause or e-stop: end the running trial attempt and wait for resume, skip or abort."""
        if self._state is SessionState.resting:
            if self._rest_end_wall is not None:
                self._rest_left_s = max(0.0, self._rest_end_wall - time.monotonic())
                self._rest_end_wall = None
        elif self._window is not None:
            self._end_window("aborted", reason="paused" if why == "pause" else "estop")
        self._set_state(SessionState.paused)
        self._decision = "interrupted"

    def _set_state(self, s: SessionState) -> None:
        with self._state_lock:
            self._state = s

    # ------------------------------------------------------------------ trials
    def _send_setpoints(self, trial: Any, start_us: int) -> tuple[np.ndarray | None, np.ndarray | None]:
        kind = _SETPOINT_KIND.get(trial.reference)
        if kind is None:
            return None, None
        dt_us = int(round(1e6 / self.telemetry_rate_hz))
        n = int(math.ceil(trial.duration_s * 1e6 / dt_us))
        t_rel_us = np.arange(n, dtype=np.int64) * dt_us
        values = np.asarray(trial.reference_at(t_rel_us * 1e-6), dtype=np.float64)
        t_us = start_us + t_rel_us
        end_us = start_us + int(round(trial.duration_s * 1e6))
        # After the trial: no force or cable speed; positions and the screen hold their last value.
        tail = 0.0 if kind in ("force_n", "cable_speed_m_s") else float(values[-1])
        self.rig.set_setpoints(Setpoints(kind, np.append(t_us, max(end_us, int(t_us[-1]) + 1)), np.append(values, tail)))  # type: ignore[arg-type]
        return t_us, values

    def _hold_setpoints(self, trial: Any) -> None:
        """Stop a trial's queued setpoints now (pause, skip, e-stop)."""
        kind = _SETPOINT_KIND.get(trial.reference)
        w = self._window
        if kind is None or w is None or w.ref_values is None or w.ref_t_us is None:
            return
        if kind in ("force_n", "cable_speed_m_s"):
            value = 0.0
        else:
            k = int(np.searchsorted(w.ref_t_us, self._last_t_us, "right")) - 1
            value = float(w.ref_values[max(0, min(k, len(w.ref_values) - 1))])
        t = max(self.rig.now_us(), self._last_t_us) + 1
        self.rig.set_setpoints(Setpoints(kind, np.array([t]), np.array([value])))  # type: ignore[arg-type]

    def _start_window(self, trial: Any, attempt: int) -> None:
        self._apply_config(self._config_for(trial), f"trial {trial.index} ({trial.kind}, {trial.condition or trial.controller})")
        start_us = int(self.rig.now_us()) + int(self.setpoint_lead_s * 1e6)
        end_us = start_us + int(round(trial.duration_s * 1e6))
        ref_t, ref_v = self._send_setpoints(trial, start_us)
        field = _REFERENCE_FIELD.get(trial.reference)
        self._window = _Window(
            trial=trial, attempt=attempt, start_us=start_us, end_us=end_us, ref_t_us=ref_t, ref_values=ref_v,
            ref_field=field,
            angle_ref=trial.reference in ("angle", "position"),
        )  # fmt: skip
        self._trial_cols = []
        self._fault_warned = 0
        self._emit("trial_start", {**trial.to_json(), "attempt": attempt, "t_start_us": start_us, "t_end_us": end_us},
                   t_us=start_us)  # fmt: skip

    def _end_window(self, status: str, **extra: Any) -> None:
        w = self._window
        if w is None:
            return
        self._write_pending()
        if status != "completed":
            try:
                self._hold_setpoints(w.trial)
            except RigError:
                pass
        t_end = w.end_us if status == "completed" else min(w.end_us, max(self._last_t_us, w.start_us))
        self._window = None
        self._emit("trial_end", {"status": status, "attempt": w.attempt, **extra}, trial_index=w.trial.index, t_us=t_end)
        if status in ("completed", "skipped"):
            self._done.add(w.trial.index)
        self.last_trial_metrics = self._metrics(w)

    def _metrics(self, w: _Window) -> dict[str, Any]:
        if not self._trial_cols:
            return {"trial_index": w.trial.index, "samples": 0}
        a = np.concatenate(self._trial_cols)
        m: dict[str, Any] = {"trial_index": w.trial.index, "kind": w.trial.kind, "samples": int(a.shape[0]),
                             "force_rmse_n": float(np.sqrt(np.mean((a[:, _FORCE] - a[:, _FORCE_REF]) ** 2)))}  # fmt: skip
        if w.angle_ref and w.ref_t_us is not None and w.ref_values is not None:
            k = np.clip(np.searchsorted(w.ref_t_us, a[:, _T], "right") - 1, 0, len(w.ref_values) - 1)
            m["angle_rmse_deg"] = float(np.sqrt(np.mean((a[:, _ANGLE] - w.ref_values[k]) ** 2)))
        return m

    def _wait_decision(self, state: SessionState) -> str:
        """Keep telemetry flowing until the operator decides, or (resting) the rest runs out."""
        self._set_state(state)
        self._decision = ""
        if state is SessionState.paused and self._auto_resume:
            self._auto_resume = False
            self._emit("resume", {"action": "resume", "value": None, "reason": "link restored"}, source="session")
            return "resume"
        while True:
            self._pump()
            d = self._decision
            if d and d != "interrupted":
                return d
            if self._state is SessionState.resting and self._rest_end_wall is not None:
                if time.monotonic() >= self._rest_end_wall:
                    return "elapsed"

    def _run_trial(self, trial: Any) -> None:
        attempt = 1
        while True:
            self._set_state(SessionState.running)
            self._decision = ""
            self._start_window(trial, attempt)
            w = self._window
            # Until a sample at or after the end arrived: then every sample of [start, end) is in.
            while self._window is w and self._last_t_us < w.end_us:  # type: ignore[union-attr]
                self._pump()
                if self._decision == "skip" and self._window is w:
                    self._end_window("skipped", reason="operator")
                    return
            if self._window is w:
                self._end_window("completed")
                if trial.kind == "calibration":
                    if self._after_calibration(trial, w.start_us):  # type: ignore[union-attr]
                        return
                    attempt += 1
                    continue
                return
            # Interrupted (pause or e-stop): wait for the operator.
            d = self._wait_decision(SessionState.paused)
            if d == "skip":
                self._emit("trial_end", {"status": "skipped", "attempt": attempt, "reason": "skipped while paused"},
                           trial_index=trial.index)  # fmt: skip
                self._done.add(trial.index)
                return
            attempt += 1  # "resume": the interrupted trial runs again from its start

    def _run_rest(self, trial: Any) -> None:
        self._emit("trial_start", {**trial.to_json(), "attempt": 1}, t_us=self._last_t_us)
        self._disarm()
        if not self.realtime:
            self._emit("rest_start", {"duration_s": trial.duration_s, "cue": trial.params.get("cue", ""), "skipped": "headless"})
            self._emit("rest_end", {"status": "skipped", "reason": "headless run"})
            self._emit("trial_end", {"status": "skipped", "attempt": 1, "reason": "headless run"})
            self._done.add(trial.index)
            return
        self._emit("rest_start", {"duration_s": trial.duration_s, "cue": trial.params.get("cue", "")})
        self._rest_end_wall = time.monotonic() + trial.duration_s
        self._rest_left_s = trial.duration_s
        status = "completed"
        while True:
            d = self._wait_decision(SessionState.resting)
            if d in ("elapsed",):
                break
            if d in ("skip_rest", "skip"):
                status = "skipped"
                break
            if d == "resume":  # after a pause during the rest: the countdown goes on
                self._rest_end_wall = time.monotonic() + self._rest_left_s
        self._rest_end_wall = None
        self._emit("rest_end", {"status": status})
        self._emit("trial_end", {"status": status, "attempt": 1})
        self._done.add(trial.index)

    def _after_calibration(self, trial: Any, start_us: int) -> bool:
        """Fit the G/A model to the sweep just run; True when the session may go on, False to redo.

        Headless (auto_accept_calibration): accepted when the fit passes its checks, else recorded
        and the session carries on with the geometric model. Otherwise the operator reviews it:
        accept (only a fit that passed), redo, or skip (keep the geometric model)."""
        from analysis.ga_fit import fit_ga_model

        a = np.concatenate(self._trial_cols) if self._trial_cols else np.zeros((0, len(Sample.FIELDS)))
        a = a[a[:, _T] >= start_us + trial.analysed_from_s * 1e6]  # the approach to the start is not part of the sweep
        try:
            fit = fit_ga_model(a[:, _ANGLE], a[:, _FORCE], sample_rate_hz=float(self.telemetry_rate_hz),
                               geometric=self._geometric_model)  # fmt: skip
        except Exception as e:  # a fit that breaks is recorded; the geometric model carries on
            self._emit("calibration_fit", {"ok": False, "problems": [f"fit failed: {e}"], "accepted": False})
            return True
        self.calibration = fit
        detail = dict(fit.to_dict())
        if self.auto_accept_calibration:
            decision = "accept_calibration" if fit.ok else "geometric model kept (fit failed its checks)"
        else:
            self._emit("calibration_fit", {**detail, "accepted": None, "awaiting": "operator"})
            decision = self._wait_decision(SessionState.reviewing_calibration)
            self._set_state(SessionState.running)
            if decision == "redo_calibration":
                self._emit("calibration_fit", {**detail, "accepted": False, "decision": "redo"})
                return False
            if decision != "accept_calibration":
                decision = "geometric model kept (operator skipped)"
        if decision != "accept_calibration":
            self._emit("calibration_fit", {**detail, "accepted": False, "decision": decision})
            return True
        ga = fit.to_config(self._geometric_model)
        self._ga_model = ga
        self._calibration_accepted = True
        ga_dict = dataclasses.asdict(ga)
        self._emit("calibration_fit", {**detail, "accepted": True, "decision": "accepted", "ga_model": ga_dict})
        assert self._writer is not None
        self._write_pending()
        self._writer.add_attachment("calibration-fit.json", "application/json",
                                    json.dumps({"fit": detail, "ga_model": ga_dict}, indent=1, default=_json_default).encode(),
                                    int(self._log_ns(self._last_t_us)))  # fmt: skip
        if self._config is not None:
            self._apply_config(dataclasses.replace(self._config, ga_model=ga), "calibration accepted", arm=self._armed)
        return True

    # ------------------------------------------------------------------ the run
    def run(self) -> SessionState:
        """Run the session to its end; returns finished, aborted or faulted."""
        if self._state is not SessionState.idle:
            raise ActionNotAllowed(f"run() is possible once, the session is {self._state.value}")
        self._set_state(SessionState.running)
        rig_name = "rig"
        try:
            self._open_archive()
        except ArchiveWriteError as e:
            self.error = str(e)
            self._set_state(SessionState.faulted)
            return self._state
        try:
            info = self.rig.open()
            rig_name = f"{info.name} {info.firmware}".strip()
            self._t0_us = self._last_t_us = int(self.rig.now_us())
            self._start_ns = time.time_ns()
            self._write_header(rig_name)
            self._emit("session_start", {"protocol": self.protocol.name, "seed": self.seed, "part": self.part,
                                         "session_id": self.session_id, "start_trial_index": self.start_trial_index,
                                         "realtime": self.realtime, "participant": self.participant.id})  # fmt: skip
            if self._calibration_accepted and self._ga_model is not None and self.resumed_from is not None:
                # Carried over, and archived again so that every part names the model it ran with.
                ga_dict = dataclasses.asdict(self._ga_model)
                self._emit("calibration_fit", {"accepted": True, "decision": f"carried over from {self.resumed_from.name}",
                                               "ga_model": ga_dict})  # fmt: skip
                self._write_pending()
                self._writer.add_attachment("calibration-fit.json", "application/json",  # type: ignore[union-attr]
                                            json.dumps({"fit": None, "ga_model": ga_dict, "carried_over_from": self.resumed_from.name},
                                                       indent=1, default=_json_default).encode(), self._start_ns)  # fmt: skip
            previous_condition: str | None = None
            for trial in self.trials:
                if trial.index < self.start_trial_index or trial.index in self._done:
                    continue
                self._current_trial = trial
                if trial.kind == "rest":
                    self._run_rest(trial)
                    continue
                if trial.condition != previous_condition and trial.condition is not None:
                    self._emit("condition_start", {"condition": trial.condition})
                    previous_condition = trial.condition
                self._run_trial(trial)
            self._final_status = "completed"
        except _Stop:
            self._final_status = self._stop_status or "aborted"
        except ArchiveWriteError as e:
            self.error = str(e)
            self._final_status = "faulted"
        except (RigError, ConfigError) as e:
            self.error = f"rig error: {e}"
            self._final_status = "faulted"
        finally:
            self._finish()
        return self._state

    def _finish(self) -> None:
        status = self._final_status
        try:
            if self._window is not None:
                try:
                    self._end_window("faulted" if status == "faulted" else "aborted")
                except (ArchiveWriteError, RigError, _Stop):
                    self._window = None
            try:
                self._disarm()
            except RigError:
                pass
            try:
                self._emit("session_end", {"status": status, **({"error": self.error} if self.error else {})})
            except ArchiveWriteError as e:
                self.error = self.error or str(e)
                status = "faulted"
        finally:
            try:
                self.rig.close()
            except RigError:
                pass
            if self._writer is not None:
                try:
                    self._write_pending()
                except ArchiveWriteError as e:
                    self.error = self.error or str(e)
                    status = "faulted"
                try:
                    self._writer.close()
                except ArchiveWriteError as e:
                    self.error = self.error or str(e)
                    status = "faulted"
            self._current_trial = None
            self._set_state({"completed": SessionState.finished, "aborted": SessionState.aborted}.get(status, SessionState.faulted))


def _fault_names(bits: int) -> list[str]:
    return [f.name for f in Fault if f.value & bits and f.name]


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    if isinstance(o, enum.Enum):
        return o.value
    raise TypeError(f"not JSON-serialisable: {type(o).__name__}")
