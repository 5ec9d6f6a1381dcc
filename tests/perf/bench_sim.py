"""Benchmark: how fast the simulated rig runs its closed loop, unpaced, on one core.

`sim_realtime_factor` = simulated seconds per second of this process's CPU time
(`time.process_time`; the simulation is single-threaded, so on an idle core this
is wall time; on a shared machine wall time also counts other processes' turns,
which is reported separately as `sim_realtime_factor_wall`). The workload: the suit
with a simulated participant following a 0.2 Hz sine on the screen under IF
(controller at 1 kHz with one sample of delay, 10 plant sub-steps of 100 us per
period, participant, IMU, load cell, encoder), through `SimRig.samples()` with
its default 50 ms chunks, telemetry at 200 Hz turned into `rig.Sample`s. One
warm-up call first, so numba's compile (or cache load) is not counted; best of
three runs.

What limits it (printed as the split): the jitted kernel (~1.5 us per control
period, most of it the ten plant sub-steps), then the Python around each chunk
(setpoint lookup, noise slices, the kernel call) and building the `rig.Sample`
objects (a frozen dataclass each, a few us apiece).
"""
from __future__ import annotations

import time

import numpy as np

from rig import RigConfig, Setpoints
from rig.config import Anthropometrics, CableGeometry
from rig.ga_model import geometric_ga_model
from sim import SimRig
from sim import plant

SIM_S = 20.0
REPEATS = 3


def _rig(controller: str, end_effector: str) -> SimRig:
    ga = geometric_ga_model(Anthropometrics(), CableGeometry())
    ref = "ga_model" if end_effector in ("suit", "pendulum") and controller in ("DF", "DFF", "IF") else "setpoint"
    rig = SimRig(seed=1, chunk_s=0.05)
    rig.open()
    rig.configure(RigConfig(controller=controller, reference_source=ref, ga_model=ga, end_effector=end_effector))
    rig.arm()
    t_us = np.arange(0, int((REPEATS * 2 * SIM_S + 10) * 1e6), 10_000, dtype=np.int64)
    t_s = t_us * 1e-6
    if end_effector in ("suit", "pendulum"):
        rig.set_setpoints(Setpoints("display_angle_deg", t_us, 50.0 + 40.0 * np.sin(2 * np.pi * 0.2 * t_s)))
    rig.set_setpoints(Setpoints("force_n", t_us, 77.5 + 72.5 * np.sin(2 * np.pi * 0.5 * t_s)))
    rig.samples()  # warm-up: compile or load the cached kernel
    return rig


def _factor(rig: SimRig, step, sim_s: float) -> tuple[float, float]:
    """(sim s per CPU s, sim s per wall s) of calling step() until sim_s have passed."""
    cpu0, wall0, sim0 = time.process_time(), time.perf_counter(), rig.now_us()
    while rig.now_us() - sim0 < sim_s * 1e6:
        step()
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    return sim_s / cpu, sim_s / wall


def main() -> None:
    rig = _rig("IF", "suit")
    full = [_factor(rig, rig.samples, SIM_S) for _ in range(REPEATS)]
    rows = [_factor(rig, lambda: rig._advance_rows(50), SIM_S) for _ in range(REPEATS)]
    kernel_s = [0.0]
    original = plant.run_chunk

    def timed(*args):
        t0 = time.process_time()
        n = original(*args)
        kernel_s[0] += time.process_time() - t0
        return n

    plant.run_chunk = timed
    try:
        cpu0 = time.process_time()
        _factor(rig, rig.samples, SIM_S)
        total = time.process_time() - cpu0
    finally:
        plant.run_chunk = original
    print(f"sim_realtime_factor: {max(f for f, _ in full):.0f}")
    print(f"sim_realtime_factor_wall: {max(w for _, w in full):.0f}")
    print(f"sim_realtime_factor_without_samples: {max(f for f, _ in rows):.0f}")
    print(f"sim_kernel_share_percent: {100.0 * kernel_s[0] / total:.0f}")
    print(f"sim_kernel_us_per_control_period: {kernel_s[0] / (SIM_S * 1000.0) * 1e6:.2f}")
    for controller, ee in (("DF", "fixed"), ("IF", "fixed"), ("DF", "suit"), ("DFF", "pendulum"), ("position", "suit")):
        r = _rig(controller, ee)
        f = max(_factor(r, r.samples, SIM_S / 2)[0] for _ in range(2))
        print(f"sim_realtime_factor_{controller}_{ee}: {f:.0f}")


if __name__ == "__main__":
    main()
