"""Serial link figures: 1 kHz telemetry from `exoconsole emulate` (its own process,
as in use) over a pseudo-terminal for 60 s, command-to-ACK round trips seen by
the caller, and the decoder's throughput.

    serial_frames_lost: telemetry samples missing from the sequence, plus frames lost on the wire
    serial_rtt_p99_ms: 99th percentile of set_setpoints() -> ACK, one small block every 100 ms
    serial_rtt_median_ms, serial_heartbeat_rtt_p99_ms, serial_crc_errors, serial_frames_per_s
    wire_decode_frames_per_s: telemetry frames per second through Decoder.feed
"""
from __future__ import annotations

import re
import subprocess
import sys
import time

import numpy as np

from rig import wire
from rig.config import RigConfig
from rig.interface import LinkLost, Sample, Setpoints
from rig.serial_rig import SerialRig

DURATION_S = float(sys.argv[1]) if len(sys.argv) > 1 else 60.0  # the issue asks for 60 s


def bench_link() -> None:
    emu = subprocess.Popen([sys.executable, "-m", "console.cli", "emulate", "--seed", "1"],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)  # fmt: skip
    try:
        line = emu.stdout.readline() if emu.stdout else ""
        m = re.search(r"on (\S+)", line)
        if not m:
            raise SystemExit(f"emulator did not print its path: {line!r}")
        with SerialRig(m.group(1)) as rig:
            rig.configure(RigConfig(controller="DF", telemetry_rate_hz=1000, end_effector="fixed"))
            rig.arm()
            t_start = rig.now_us() + 100_000
            t = t_start + np.arange(int(DURATION_S * 1000) + 2000, dtype=np.int64) * 1000
            rig.set_setpoints(Setpoints("force_n", t, 40.0 + 30.0 * np.sin(2 * np.pi * 0.5 * (t - t_start) * 1e-6)))
            rig.samples(0.1)  # drain what came before the measurement
            n, first_seq, last_seq, rtts_ms = 0, None, None, []
            end = time.monotonic() + DURATION_S
            next_cmd = time.monotonic()
            link_losses = 0
            while time.monotonic() < end:
                try:
                    for s in rig.samples(0.02):
                        first_seq = s.seq if first_seq is None else first_seq
                        last_seq = s.seq
                        n += 1
                    if time.monotonic() >= next_cmd:
                        next_cmd += 0.1
                        now = rig.now_us() + 50_000
                        t0 = time.perf_counter()
                        rig.set_setpoints(Setpoints("display_angle_deg", np.array([now]), np.array([10.0])))
                        rtts_ms.append((time.perf_counter() - t0) * 1e3)
                except LinkLost as exc:
                    # Keep measuring: the samples missed while the link was down count as lost.
                    link_losses += 1
                    print(f"# link lost at {DURATION_S - (end - time.monotonic()):.1f} s: {exc}", flush=True)
                    while not rig.link_stats().connected and time.monotonic() < end:
                        time.sleep(0.05)
                    if rig.link_stats().connected:
                        rig.arm()
            stats = rig.link_stats()
            rig.disarm()
        expected = (last_seq - first_seq + 1) if first_seq is not None else int(DURATION_S * 1000)
        lost = max(expected - n, int(stats.extra["telemetry_samples_lost"])) + stats.frames_lost
        print(f"serial_frames_lost: {lost}")
        print(f"# expected {expected} got {n} telemetry gaps {stats.extra['telemetry_samples_lost']:.0f} wire gaps {stats.frames_lost}")
        print(f"serial_rtt_p99_ms: {np.percentile(rtts_ms, 99):.2f}")
        print(f"serial_rtt_median_ms: {np.median(rtts_ms):.2f}")
        print(f"serial_heartbeat_rtt_p99_ms: {stats.extra['rtt_p99_ms']:.2f}")
        print(f"serial_crc_errors: {stats.crc_errors}")
        print(f"serial_link_losses: {link_losses}")
        print(f"serial_heartbeat_gap_max_ms: {stats.extra['heartbeat_gap_max_ms']:.1f}")
        print(f"serial_telemetry_samples: {n}")
    finally:
        emu.terminate()
        rest, _ = emu.communicate(timeout=10)
        for line in rest.splitlines():
            if line.startswith("served:"):
                print(f"# emulator {line}")


def bench_decoder() -> None:
    frames = [wire.encode(Sample(i * 1000, i, 45.0, 1.0, 30.0, 31.0, 32.0, 0.0, 900.0, 0.01, 34.0, 3, 0), i & 0xFFFF)
              for i in range(100_000)]  # fmt: skip
    stream = b"".join(frames)
    chunks = [stream[i:i + 4096] for i in range(0, len(stream), 4096)]
    best = 0.0
    for _ in range(3):
        d = wire.Decoder()
        t0 = time.perf_counter()
        n = sum(len(d.feed(c)) for c in chunks)
        best = max(best, n / (time.perf_counter() - t0))
    print(f"wire_decode_frames_per_s: {best:.0f}")


if __name__ == "__main__":
    bench_decoder()
    bench_link()
