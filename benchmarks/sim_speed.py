"""Simulation speed of the rig physics, as a multiple of real time.

Baseline: real time = 51 200 samples of every channel per second. The
target is >= 20x real time (>= 1.02 M samples/s of simulated time) for the
default rig on one core, producing all digitizer channels (force,
displacement and acceleration, plus the drive and current monitors).

Each case advances in 0.1 s blocks (as a streaming digitizer would) after a
0.2 s settle, and reports the best of three runs, by wall clock and by CPU
time of this process (CPU time is the fairer number on a shared machine).

The coupled fin as the rig's structure (``[sim] structure = "fin"``,
``rigctl.sim.fin_physics``: 43 DOF stepped sample by sample by implicit
Newmark) is measured too; its target is to keep up with real time (>= 1x,
what ``rigctl run --sim`` needs without --fast), reported on its own line.

Run: python benchmarks/sim_speed.py [seconds-per-case]
"""

from __future__ import annotations

import sys
import time

from rigctl.sim import RigConfig, RigPhysics
from rigctl.sim.fin_physics import FinRigPhysics
from rigctl.sim.record import PAPER_LEVELS_VPP

FS = 51200
BLOCK = 5120


def run_case(cfg: RigConfig, drive: dict, seconds: float, physics=RigPhysics) -> tuple[float, float, int]:
    best_wall = best_cpu = float("inf")
    events = 0
    for _ in range(3):
        ph = physics(cfg)
        ph.set_amplifier(True, cfg.amplifier.gain_v_per_v)
        ph.set_drive(**drive)
        ph.advance(int(0.2 * FS))
        n_blocks = max(1, int(round(seconds * FS / BLOCK)))
        w0, c0 = time.perf_counter(), time.process_time()
        for _ in range(n_blocks):
            ph.advance(BLOCK)
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        sim = n_blocks * BLOCK / FS
        best_wall, best_cpu = min(best_wall, wall / sim), min(best_cpu, cpu / sim)
        events = sum(ph.event_counts.values())
    return 1.0 / best_wall, 1.0 / best_cpu, events


def main(argv):
    seconds = float(argv[1]) if len(argv) > 1 else 2.0
    base = RigConfig()
    cases = []
    for f, (lo, hi) in PAPER_LEVELS_VPP.items():
        for label, vpp in (("low ", lo), ("high", hi)):
            cases.append((f"paper {f:>4.0f} Hz {label} ({vpp} Vpp)", base,
                          dict(waveform="SIN", frequency_hz=f, amplitude_vpp=vpp)))
    cases.append(("output off (rest)", base, dict(waveform="SIN", frequency_hz=10.0, amplitude_vpp=0.0,
                                                  output_on=False)))
    cases.append(("noise 0-500 Hz, 1 Vpp", base, dict(waveform="NOIS", frequency_hz=0.0, amplitude_vpp=1.0,
                                                      noise_bandwidth_hz=500.0)))
    extras = {
        "extra: wing mode": {"wing_mode": {"enabled": True}},
        "extra: cubic stiffness": {"cubic_stiffness": {"enabled": True}},
        "extra: Bouc-Wen hysteresis": {"hysteresis": {"enabled": True}},
    }
    for name, ex in extras.items():
        cases.append((f"{name}, 30 Hz 1.4 Vpp", RigConfig.from_dict({"extra": ex}),
                      dict(waveform="SIN", frequency_hz=30.0, amplitude_vpp=1.4)))
    print(f"sample rate {FS} S/s, 5 digitizer channels, {seconds:g} s simulated per case, 0.1 s blocks")
    print("baseline: 1x real time = 51 200 samples/s per channel; target >= 20x for the default rig")
    print(f"{'case':44s} {'wall x RT':>10s} {'CPU x RT':>10s} {'events/s':>9s}")
    default_cpu = []
    for name, cfg, drive in cases:
        wall, cpu, events = run_case(cfg, drive, seconds)
        if not name.startswith("extra"):
            default_cpu.append(cpu)
        print(f"{name:44s} {wall:10.1f} {cpu:10.1f} {events / seconds:9.0f}")
    worst = min(default_cpu)
    mean = len(default_cpu) / sum(1.0 / c for c in default_cpu)
    print(f"default rig: worst {worst:.1f}x, time-weighted mean {mean:.1f}x real time (CPU); "
          f"target 20x {'met' if worst >= 20 else 'NOT met in the worst case'}")
    linear = RigConfig.from_dict({"hinge": {"K1": base.hinge.K2, "K3": base.hinge.K2, "Fc": 0.0, "P": 0.0}})
    fin_cases = [
        ("fin: paper hinge 60 Hz 0.4 Vpp (stick-slip)", base, dict(waveform="SIN", frequency_hz=60.0,
                                                                     amplitude_vpp=0.4)),
        ("fin: paper hinge 100 Hz 3 Vpp (past the stops)", base, dict(waveform="SIN", frequency_hz=100.0,
                                                                        amplitude_vpp=3.0)),
        ("fin: linear hinge, noise 0-400 Hz 1 Vpp", linear, dict(waveform="NOIS", frequency_hz=0.0,
                                                                 amplitude_vpp=1.0, noise_bandwidth_hz=400.0)),
        ("fin: output off (rest)", base, dict(waveform="SIN", frequency_hz=10.0, amplitude_vpp=0.0,
                                              output_on=False)),
    ]
    fin_cpu = []
    for name, cfg, drive in fin_cases:
        wall, cpu, events = run_case(cfg, drive, seconds, FinRigPhysics)
        fin_cpu.append(cpu)
        print(f"{name:44s} {wall:10.1f} {cpu:10.1f} {events / seconds:9.0f}")
    print(f"fin rig: worst {min(fin_cpu):.2f}x real time (CPU); target >= 1x (keeps up) "
          f"{'met' if min(fin_cpu) >= 1 else 'NOT met'}")


if __name__ == "__main__":
    main(sys.argv)
