"""Benchmark: how fast the simulated rig runs its closed loop, unpaced, on one core.

Prints `sim_realtime_factor: N` = simulated seconds per wall second for the suit
with a participant following a sine on the screen under IF (controller at 1 kHz,
10 plant sub-steps per period, participant, IMU, load cell, encoder, telemetry at
200 Hz turned into `rig.Sample`s), after one warm-up call so that numba's compile
(or cache load) is not counted. Also prints the figure for each controller and
end effector, and how the time splits between the jitted kernel and the Python
around it (what limits the figure).
"""
from __future__ import annotations

import time

import numpy as np

from rig import RigConfig, Setpoints
from rig.config import Anthropometrics, CableGeometry
from rig.ga_model import geometric_ga_model
from sim import SimRig

SIM_S = 60.0


def _run(controller: str, end_effector: str, sim_s: float = SIM_S) -> tuple[float, float]:
    ga = geometric_ga_model(Anthropometrics(), CableGeometry())
    ref = "ga_model" if end_effector in ("suit", "pendulum") and controller in ("DF", "DFF", "IF") else "setpoint"
    rig = SimRig(seed=1, chunk_s=0.05)
    rig.open()
    rig.configure(RigConfig(controller=controller, reference_source=ref, ga_model=ga, end_effector=end_effector))
    rig.arm()
    t_us = np.arange(0, int((sim_s + 2) * 1e6), 10_000, dtype=np.int64)
    t_s = t_us * 1e-6
    if end_effector in ("suit", "pendulum"):
        rig.set_setpoints(Setpoints("display_angle_deg", t_us, 50.0 + 40.0 * np.sin(2 * np.pi * 0.2 * t_s)))
    rig.set_setpoints(Setpoints("force_n", t_us, 77.5 + 72.5 * np.sin(2 * np.pi * 0.5 * t_s)))
    rig.samples()  # warm-up: compile or load the cached kernel
    kernel_s = 0.0
    start = time.process_time()
    sim0 = rig.now_us()
    n = 0
    while rig.now_us() - sim0 < sim_s * 1e6:
        n += len(rig.samples())
    wall = time.process_time() - start
    # time the kernel alone on the same workload (rows only, no Samples)
    start = time.process_time()
    sim1 = rig.now_us()
    while rig.now_us() - sim1 < sim_s * 1e6 / 4:
        rig._advance_rows(50)
    kernel_s = (time.process_time() - start) * 4
    return sim_s / wall, sim_s / kernel_s


def main() -> None:
    factor, kernel_factor = _run("IF", "suit")
    print(f"sim_realtime_factor: {factor:.0f}")
    print(f"sim_kernel_only_realtime_factor: {kernel_factor:.0f}")
    for controller, ee in (("DF", "fixed"), ("IF", "fixed"), ("DF", "suit"), ("DFF", "pendulum"), ("position", "suit")):
        f, _ = _run(controller, ee, sim_s=20.0)
        print(f"sim_realtime_factor_{controller}_{ee}: {f:.0f}")


if __name__ == "__main__":
    main()
