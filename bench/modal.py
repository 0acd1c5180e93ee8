"""Linear modal identification of one record (hysid.modal, issue 22 point 1): its cost, its accuracy on data of
the model, and what it finds on the Painter Street Overpass.

- cost: identify_modes (moving windows and channel checks included, and alternated with it without the checks) on 30 s
  of Kanai-Tajimi ground motion (0.2 g) and the five floor
  accelerations of the paper's building made linear, at dt 0.01 and 0.005 s, 5 % noise: CPU and wall seconds,
  median of `--repeat` runs;
- accuracy: the same record at 0 and 5 % noise (16 noise seeds at 5 %) against the closed form (the eigenvalues
  of the state matrix [[0, I], [-M^-1 K, -M^-1 C]]): frequency and damping errors per mode, and the MAC of the
  shapes; then one 3 Hz, 5 %-damped oscillator seen by one channel;
- Painter Street (tests/data/cesmd/CE89324, six events): ground = channel 3 (base of the centre bent), response
  = channel 7 (girder at the centre bent), 30 s from the first arrival (the first sample where |ag| exceeds
  5 % of its peak, less 1 s); each event's modes with the module's rules, with the stability tolerances widened
  3 times, and (beyond the issue's case) with the mean of the three ground channels 3, 17 and 20 as the input
  (the deck is driven at its abutments too: bench/real_records.py); the moving windows' first-mode frequency
  against the window's peak input; and, as an independent reference, the frequency where the girder-to-base
  transfer function (Welch H1, 8 s segments) peaks between 1 and 8 Hz.

usage: python bench/modal.py [--repeat 5] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np
from scipy import signal

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hysid import Building  # noqa: E402
from hysid.modal import identify_modes  # noqa: E402
from hysid.problem import add_noise  # noqa: E402
from hysid.records import G  # noqa: E402
from hysid.simulator import Simulator  # noqa: E402
from hysid.strongmotion import read_event  # noqa: E402
from hysid.synthetic import kanai_tajimi  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_modal import closed_form, mac  # noqa: E402  (the tests' closed-form reference)

DATA = Path(__file__).resolve().parents[1] / "tests" / "data" / "cesmd" / "CE89324"
FLOORS = [f"a[{i}]" for i in range(1, 6)]
GROUND, GIRDER, ABUTMENT_GROUNDS = 3, 7, (17, 20)
SEEDS = 16


def paper_data(dt: float) -> tuple[Building, np.ndarray, dict[str, np.ndarray]]:
    b = Building.paper(5)
    b.alpha[:] = 1.0
    rec = kanai_tajimi(30.0, dt, np.random.default_rng(1), pga_g=0.2)
    with Simulator(5, outputs=FLOORS) as sim:
        resp = sim.run(b, rec)
    return b, rec.ag, {name: resp[name] for name in FLOORS}


def cost(repeat: int) -> list[dict]:
    """CPU and wall seconds of identify_modes (windows included) at two sampling steps."""
    rows = []
    for dt in (0.01, 0.005):
        _, ag, clean = paper_data(dt)
        measured = add_noise(clean, 0.05, np.random.default_rng(2))
        identify_modes(ag, measured, dt)   # the first call pays for imports and caches
        wall, cpu, unchecked = [], [], []
        for _ in range(repeat):
            w0, c0 = time.perf_counter(), time.process_time()
            est = identify_modes(ag, measured, dt)
            wall.append(time.perf_counter() - w0)
            cpu.append(time.process_time() - c0)
            # alternated in the same run: the channel checks' share (hysid.modal.channels_left_out)
            c0 = time.process_time()
            identify_modes(ag, measured, dt, check_channels=False)
            unchecked.append(time.process_time() - c0)
        rows.append({"dt": dt, "samples": ag.size, "channels": len(measured), "wall_s": float(np.median(wall)),
                     "cpu_s": float(np.median(cpu)), "unchecked_cpu_s": float(np.median(unchecked)),
                     "decimation": est.decimation, "block_rows": est.block_rows,
                     "orders": len(est.orders), "windows": len(est.windows), "modes": len(est.modes)})
        r = rows[-1]
        print(f"  dt {dt:g} s, {r['samples']} samples x {r['channels']} channels: wall {r['wall_s']:.3f} s, "
              f"CPU {r['cpu_s']:.3f} s (median of {repeat}; decimation {r['decimation']}, {r['block_rows']} block "
              f"rows, {r['orders']} orders, {r['windows']} windows, {r['modes']} modes); without the channel "
              f"checks {r['unchecked_cpu_s']:.3f} s, {r['cpu_s'] / r['unchecked_cpu_s']:.2f}x")
    return rows


def accuracy() -> dict:
    """Errors against the closed form: the paper's building at 0 and 5 % noise, one channel of an oscillator."""
    b, ag, clean = paper_data(0.01)
    f_true, z_true, shapes = closed_form(b)
    result = {"reference": {"frequency": f_true.tolist(), "damping": z_true.tolist()}}
    for noise, seeds in ((0.0, [None]), (0.05, list(range(SEEDS)))):
        ef, ez, macs, missing = [], [], [], 0
        for seed in seeds:
            data = clean if seed is None else add_noise(clean, noise, np.random.default_rng(seed))
            est = identify_modes(ag, data, 0.01, windows=False)
            if len(est.modes) != f_true.size:
                missing += 1
                continue
            ef.append([100 * (m.frequency / f_true[j] - 1) for j, m in enumerate(est.modes)])
            ez.append([100 * (m.damping / z_true[j] - 1) for j, m in enumerate(est.modes)])
            macs.append([mac(np.array([m.shape[n] for n in FLOORS]), shapes[:, j]) for j, m in enumerate(est.modes)])
        ef, ez, macs = np.array(ef), np.array(ez), np.array(macs)
        key = f"paper_{noise:g}"
        result[key] = {"runs": len(seeds), "missing": missing, "frequency_error_pct_mean": ef.mean(0).tolist(),
                       "frequency_error_pct_max": np.abs(ef).max(0).tolist(),
                       "damping_error_pct_mean": ez.mean(0).tolist(), "damping_error_pct_std": ez.std(0).tolist(),
                       "damping_error_pct_max": np.abs(ez).max(0).tolist(), "mac_min": macs.min(0).tolist()}
        print(f"  paper building, {100 * noise:g} % noise ({len(seeds)} run{'s' if len(seeds) > 1 else ''}, "
              f"{missing} without all 5 modes):")
        for j in range(f_true.size):
            spread = f" (std {ez[:, j].std():.1f}, max |.| {np.abs(ez[:, j]).max():.1f})" if len(seeds) > 1 else ""
            print(f"    mode {j + 1}: {f_true[j]:.4f} Hz, damping {100 * z_true[j]:.3f} %: frequency error "
                  f"{ef[:, j].mean():+.3f} % (max |.| {np.abs(ef[:, j]).max():.3f}), damping error "
                  f"{ez[:, j].mean():+.1f} %{spread}, MAC >= {macs[:, j].min():.4f}")
    w = 2 * math.pi * 3.0
    one = Building(m=[1.0], k=[w * w], c=[2 * 0.05 * w], alpha=[1.0], beta=[0.5], gamma=[0.5], n=[2.0])
    rec = kanai_tajimi(30.0, 0.01, np.random.default_rng(1), pga_g=0.2)
    with Simulator(1, outputs=["a[1]"]) as sim:
        c1 = {"a[1]": sim.run(one, rec)["a[1]"]}
    ef, ez = [], []
    for seed in range(SEEDS):
        est = identify_modes(rec.ag, add_noise(c1, 0.05, np.random.default_rng(seed)), 0.01, windows=False)
        if len(est.modes) == 1:
            ef.append(100 * (est.modes[0].frequency / 3 - 1))
            ez.append(100 * (est.modes[0].damping / 0.05 - 1))
    result["oscillator_0.05"] = {"runs": SEEDS, "found": len(ef),
                                 "frequency_error_pct_max": float(np.max(np.abs(ef))),
                                 "damping_error_pct_mean": float(np.mean(ez)),
                                 "damping_error_pct_std": float(np.std(ez))}
    print(f"  one channel, 3 Hz, 5 % damping, 5 % noise ({SEEDS} runs, {len(ef)} with exactly one mode): frequency "
          f"error max |.| {np.max(np.abs(ef)):.3f} %, damping error {np.mean(ez):+.2f} % (std {np.std(ez):.2f})")
    return result


def painter_event(folder: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float]:
    """Ground (channel 3), mean ground (3, 17, 20) and girder accelerations [m/s2] of an event, 30 s from its first
    arrival (on channel 3); dt; the start [s]."""
    channels = read_event(folder)
    used = (GROUND, GIRDER) + ABUTMENT_GROUNDS
    dt = channels[GROUND].dt
    if any(channels[c].dt != dt for c in used):
        raise ValueError(f"{folder.name}: channels {used} do not share one step")
    n = min(channels[c].accel.size for c in used)   # the 1992 aftershocks' recorders differ by a few samples
    ag, y = channels[GROUND].accel_si[:n], channels[GIRDER].accel_si[:n]
    mean = np.mean([channels[c].accel_si[:n] for c in (GROUND,) + ABUTMENT_GROUNDS], axis=0)
    first = int(np.argmax(np.abs(ag) > 0.05 * np.max(np.abs(ag))))
    i0 = max(0, first - int(round(1.0 / dt)))
    i1 = min(n, i0 + int(round(30.0 / dt)) + 1)
    return ag[i0:i1], mean[i0:i1], y[i0:i1], dt, i0 * dt


def transfer_peak(ag: np.ndarray, y: np.ndarray, dt: float) -> float:
    """The frequency [Hz] where the H1 estimate of the girder-to-base transfer function peaks in 1-8 Hz."""
    fs, segment = 1 / dt, int(round(8 / dt))
    f, puu = signal.welch(ag, fs, nperseg=segment)
    _, puy = signal.csd(ag, y, fs, nperseg=segment)
    band = (f > 1) & (f < 8)
    return float(f[band][np.argmax(np.abs(puy[band] / puu[band]))])


def painter() -> list[dict]:
    rows = []
    for folder in sorted(p for p in DATA.iterdir() if p.is_dir()):
        ag, mean, y, dt, start = painter_event(folder)
        row = {"event": folder.name, "dt": dt, "start_s": start, "pga_g": float(np.max(np.abs(ag)) / G),
               "transfer_peak_hz": transfer_peak(ag, y, dt)}
        print(f"  {folder.name}: dt {dt:g} s, from {start:.2f} s, PGA {row['pga_g']:.3f} g, transfer-function peak "
              f"{row['transfer_peak_hz']:.2f} Hz")
        cases = [("ground 3", ag, 1.0), ("ground 3, tolerances x3", ag, 3.0), ("mean ground 3, 17, 20", mean, 1.0)]
        for label, ground, tolerance in cases:
            est = identify_modes(ground, {f"ch{GIRDER}": y}, dt, tolerance=tolerance)
            row[label] = est.to_dict()
            print(f"    {label}: {len(est.modes)} modes (fmax {est.fmax:.2f} Hz, decimation {est.decimation}, order "
                  f"{est.order}: {est.rule}; {est.wall_time:.3f} s)")
            for line in est.summary():
                print(f"      {line}")
            if est.windows:
                print(f"      windows of {est.window:g} s, first mode [Hz] @ peak input [g]: "
                      + ", ".join(f"{w.frequency:.2f} @ {w.amplitude / G:.3f}"
                                  for w in sorted(est.windows, key=lambda w: w.amplitude)))
            else:
                print(f"      windows of {est.window:g} s: none with a stable mode")
        rows.append(row)
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="runs per cost measurement (the median is printed)")
    ap.add_argument("--json", help="write the numbers to this file")
    args = ap.parse_args()
    t0 = time.perf_counter()
    print(f"hysid.modal on {platform.processor() or platform.machine()}, Python {platform.python_version()}")
    print("cost (30 s record, 5 channels, 5 % noise, moving windows included):")
    out = {"cost": cost(args.repeat)}
    print("accuracy against the closed form:")
    out["accuracy"] = accuracy()
    print("Painter Street Overpass, transverse (ground channel 3, girder channel 7):")
    out["painter"] = painter()
    out["bench_wall_s"] = time.perf_counter() - t0
    print(f"bench: {out['bench_wall_s']:.1f} s")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
