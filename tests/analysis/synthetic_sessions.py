"""Synthetic session archives with known answers, written with the mcap library as `console/ARCHIVE.md` says.

The plant in each is chosen so that every metric has a closed-form value:
bench steps follow a first-order lag (rise time tau ln 9), suit angles follow
the reference through a first-order lag (bandwidth from tau) and the measured
force is the G/A reference delayed by a pure delay (lag = the delay).
"""
from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.writer import Writer

RATE_HZ = 200
T0_US = 1_000_000
START_NS = 1_700_000_000_000_000_000
TEL_FIELDS = ("t_us", "seq", "angle_deg", "angular_velocity_deg_s", "force_n", "force_ref_n", "command_force_n",
              "command_speed_m_s", "motor_speed_rpm", "cable_speed_m_s", "motor_force_n", "status", "faults",
              "trial_index")  # fmt: skip


@dataclass
class SyntheticTrial:
    """One trial: the trial JSON fields and a function of t (s from trial start) giving the signals."""

    kind: str
    condition: str | None
    duration_s: float
    params: dict[str, Any]
    signals: Callable[[np.ndarray], dict[str, np.ndarray]]  # -> angle_deg, force_n, force_ref_n, ref_angle_deg|ref_force_n
    analysed_from_s: float = 0.0
    reference: str = "angle"
    status: str = "completed"


@dataclass
class SyntheticSession:
    protocol: str
    kind: str
    participant: str
    trials: list[SyntheticTrial]
    gap_s: float = 0.5
    pre_force_n: float = 5.0
    extra_metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    extra_events: list[tuple[str, dict[str, Any]]] = field(default_factory=list)  # (type, detail) after session_start


def _schema(title: str) -> bytes:
    return json.dumps({"type": "object", "title": title}).encode()


def write_session(path: Path, s: SyntheticSession) -> Path:
    """Write `s` as a complete session archive; returns the path."""
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=512 * 1024)
        w.start(profile="", library="tests")
        ch = {}
        for topic in ("/telemetry", "/reference", "/events", "/config"):
            sid = w.register_schema(name=topic, encoding="jsonschema", data=_schema(topic))
            ch[topic] = w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        w.add_metadata("participant", {"id": s.participant, "number": "1"})
        w.add_metadata("protocol", {"name": s.protocol, "kind": s.kind, "end_effector": "suit", "seed": "1",
                                    "condition_order": json.dumps(sorted({t.condition for t in s.trials if t.condition})),
                                    "source": "builtin"})  # fmt: skip
        w.add_metadata("session", {"session_id": f"sid-{s.participant}", "part": "1", "resumed_from": "",
                                   "start_unix_ns": str(START_NS), "t0_us": str(T0_US), "rig": "sim", "assistance": "0.75"})
        for name, data in s.extra_metadata.items():
            w.add_metadata(name, data)
        seq = 0
        t_us = T0_US

        def put(topic: str, t: int, msg: dict[str, Any]) -> None:
            ns = START_NS + (t - T0_US) * 1000
            w.add_message(ch[topic], log_time=ns, publish_time=ns, data=json.dumps(msg).encode())

        def event(t: int, typ: str, idx: int, detail: dict[str, Any]) -> None:
            put("/events", t, {"t_us": t, "type": typ, "trial_index": idx, "source": "session", "detail": detail})

        tel_fmt = ('{"t_us":%d,"seq":%d,"angle_deg":%.6f,"angular_velocity_deg_s":0.0,"force_n":%.6f,"force_ref_n":%.6f,'
                   '"command_force_n":0.0,"command_speed_m_s":0.0,"motor_speed_rpm":0.0,"cable_speed_m_s":0.0,'
                   '"motor_force_n":0.0,"status":3,"faults":0,"trial_index":%d}')  # fmt: skip

        def telemetry(t: int, idx: int, angle: float, force: float, force_ref: float) -> None:
            nonlocal seq
            ns = START_NS + (t - T0_US) * 1000
            w.add_message(ch["/telemetry"], log_time=ns, publish_time=ns,
                          data=(tel_fmt % (t, seq, angle, force, force_ref, idx)).encode())
            seq += 1

        event(t_us, "session_start", -1, {})
        for typ, detail in s.extra_events:
            event(t_us, typ, -1, detail)
        start_s = 0.0
        for i, tr in enumerate(s.trials):
            for _ in range(int(s.gap_s * RATE_HZ)):  # between trials: pretension
                telemetry(t_us, -1, 0.0, s.pre_force_n, s.pre_force_n)
                t_us += 1_000_000 // RATE_HZ
            detail = {"index": i, "block": tr.kind, "condition": tr.condition, "kind": tr.kind, "controller": None,
                      "reference": tr.reference, "start_s": start_s, "duration_s": tr.duration_s,
                      "analysed_from_s": tr.analysed_from_s, "preview_s": 2.0, **tr.params}  # fmt: skip
            event(t_us, "trial_start", i, detail)
            t_s = np.arange(int(tr.duration_s * RATE_HZ)) / RATE_HZ
            sig = tr.signals(t_s)
            ref_name, ref_key = ("angle_deg", "ref_angle_deg") if "ref_angle_deg" in sig else ("force_n", "ref_force_n")
            has_ref = ref_key in sig  # a trial without an angle or force reference (e.g. cable speed) records none
            if not has_ref:
                sig[ref_key] = np.zeros(t_s.size)
            ref_fmt = '{"t_us":%d,"trial_index":' + str(i) + ',"' + ref_name + '":%.6f}'
            stamps = t_us + np.round(t_s * 1e6).astype(np.int64)
            rows = zip(stamps.tolist(), sig["angle_deg"].tolist(), sig["force_n"].tolist(), sig["force_ref_n"].tolist(),
                       sig[ref_key].tolist(), strict=True)  # fmt: skip
            for t, angle, force, force_ref, ref in rows:
                telemetry(t, i, angle, force, force_ref)
                ns = START_NS + (t - T0_US) * 1000
                if has_ref:
                    w.add_message(ch["/reference"], log_time=ns, publish_time=ns, data=(ref_fmt % (t, ref)).encode())
            t_us += int(round(tr.duration_s * 1e6))
            event(t_us, "trial_end", i, {"status": tr.status})
            start_s += tr.duration_s + s.gap_s
        event(t_us, "session_end", -1, {"status": "completed"})
        w.finish()
    return path


# --- the synthetic plants ------------------------------------------------------------------------------------


def first_order_response(t_s: np.ndarray, u: np.ndarray, tau_s: float, y0: float) -> np.ndarray:
    """Exact zero-order-hold discretisation of tau y' + y = u."""
    a = np.exp(-(t_s[1] - t_s[0]) / tau_s)
    y = np.empty_like(u)
    prev = y0
    for k in range(u.size):
        y[k] = prev
        prev = a * prev + (1 - a) * u[k]
    return y


def step_trial(condition: str, amplitude_n: float, tau_s: float, reach: float = 1.0) -> SyntheticTrial:
    hold_s, rest_s, pre_n = 4.0, 4.0, 5.0

    def sig(t: np.ndarray) -> dict[str, np.ndarray]:
        ref = np.where(t < hold_s, amplitude_n, pre_n)
        drive = np.where(t < hold_s, pre_n + reach * (amplitude_n - pre_n), pre_n)
        f = first_order_response(t, drive, tau_s, pre_n)
        return {"angle_deg": np.zeros_like(t), "force_n": f, "force_ref_n": ref, "ref_force_n": ref}

    return SyntheticTrial("step", condition, hold_s + rest_s,
                          {"amplitude_n": amplitude_n, "hold_s": hold_s, "rest_s": rest_s, "pretension_n": pre_n},
                          sig, reference="force")  # fmt: skip


def ga_force_n(angle_deg: np.ndarray) -> np.ndarray:
    """A stand-in G/A reference: smooth, positive, rising with elevation."""
    return 5.0 + 60.0 * np.sin(np.radians(angle_deg))


def sine_trial(condition: str, f_hz: float, angle_tau_s: float, force_delay_s: float) -> SyntheticTrial:
    cycles = 4
    duration = cycles / f_hz

    def sig(t: np.ndarray) -> dict[str, np.ndarray]:
        h = 1 / (1 + 2j * np.pi * f_hz * angle_tau_s)
        ref = 50 + 40 * np.sin(2 * np.pi * f_hz * t)
        ang = 50 + 40 * abs(h) * np.sin(2 * np.pi * f_hz * t + np.angle(h))
        delayed = 50 + 40 * abs(h) * np.sin(2 * np.pi * f_hz * (t - force_delay_s) + np.angle(h))
        return {"angle_deg": ang, "ref_angle_deg": ref, "force_ref_n": ga_force_n(ang), "force_n": ga_force_n(delayed)}

    return SyntheticTrial("sine", condition, duration, {"frequency_hz": f_hz, "offset_deg": 50.0, "amplitude_deg": 40.0},
                          sig, analysed_from_s=1.0 / f_hz)  # fmt: skip


def mjt_trial(condition: str, target_deg: float, angle_error_deg: float) -> SyntheticTrial:
    move_s = 1.875 * target_deg / 84.0  # peak speed 84 deg/s

    def sig(t: np.ndarray) -> dict[str, np.ndarray]:
        tau = np.clip((t - 1.0) / move_s, 0, 1)
        ref = target_deg * (10 * tau**3 - 15 * tau**4 + 6 * tau**5)
        ang = ref + angle_error_deg * np.sin(2 * np.pi * 0.5 * t)
        return {"angle_deg": ang, "ref_angle_deg": ref, "force_ref_n": ga_force_n(ang), "force_n": ga_force_n(ang) + 2.0}

    return SyntheticTrial("mjt", condition, move_s + 3.0,
                          {"target_deg": target_deg, "start_deg": 0.0, "peak_speed_deg_s": 84.0, "hold_s": 1.0}, sig)


SUIT_FREQS_HZ = (0.1, 0.2, 0.4, 0.6, 0.8, 1.0)
SUIT_ANGLE_TAU_S = {"DF": 0.25, "IF": 0.12}
SUIT_FORCE_DELAY_S = {"DF": 0.06, "IF": 0.03}


def suit_session(participant: str, freqs: Sequence[float] = SUIT_FREQS_HZ) -> SyntheticSession:
    trials: list[SyntheticTrial] = []
    for cond in ("DF", "IF"):
        trials += [mjt_trial(cond, tgt, 2.0 if cond == "DF" else 1.0) for tgt in (30.0, 60.0, 90.0)]
        trials += [sine_trial(cond, f, SUIT_ANGLE_TAU_S[cond], SUIT_FORCE_DELAY_S[cond]) for f in freqs]
    return SyntheticSession("suit-study", "suit", participant, trials)
