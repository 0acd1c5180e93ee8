"""Which reconstruction of ag between samples: linear, or which cubic? Measured against a signal known
between the samples.

A synthetic ground motion (white noise through a Kanai-Tajimi filter, an envelope, scaled to a PGA of
0.3 g) is made at 2000 Hz and low-passed (8th-order zero-phase Butterworth at 20 Hz, below the 25 Hz
Nyquist frequency of 50 Hz sampling, as a recorder's anti-alias filter); its samples at 50 and 100 Hz
are what a recorder keeps. The truth is the FMU's response to the 2000 Hz signal; each reconstruction
of the coarse samples (linear, not-a-knot spline, natural spline, Catmull-Rom) gives a response whose
floor accelerations are compared with the truth at the coarse sample times. Then noise-free data from
the truth are fitted (14 parameters) with each reconstruction, and the bias left in k and c is set
against their standard errors at 5 % noise. Finally the El Centro record: linear against not-a-knot.

usage: python bench/input_choice.py [--duration 10] [--skip-bias]
"""

from __future__ import annotations

import argparse
import platform

import numpy as np
from scipy.signal import butter, sosfiltfilt

from hysid import Building, GroundMotion, Simulator, el_centro
from hysid.demo import initial_guess
from hysid.identification import Options, identify
from hysid.problem import PAPER_PARAMETERS, Problem, add_noise
from hysid.records import G

FINE = 2000.0  # Hz
CUTOFF = 20.0  # Hz, the low-pass
RATES = (50.0, 100.0)
FORMS = ("linear", "not-a-knot", "natural", "catmull-rom")
CHANNELS = [f"a[{i}]" for i in range(1, 6)]


def synthetic_motion(duration: float, seed: int = 7) -> GroundMotion:
    """Kanai-Tajimi filtered white noise (2.5 Hz, damping 0.6) with a rise-hold-decay envelope, low-passed."""
    rng = np.random.default_rng(seed)
    n = int(round(duration * FINE)) + 1
    t = np.arange(n) / FINE
    w = np.fft.rfftfreq(n, 1 / FINE) * 2 * np.pi
    wg, zg = 2 * np.pi * 2.5, 0.6
    kt = (wg ** 2 + 2j * zg * wg * w) / (wg ** 2 - w ** 2 + 2j * zg * wg * w)
    hp = w ** 2 / (0.5 ** 2 - w ** 2 + 2j * 0.7 * 0.5 * w + 1e-30)  # Clough-Penzien: no drift at low frequency
    ag = np.fft.irfft(np.fft.rfft(rng.standard_normal(n)) * kt * hp, n)
    envelope = np.minimum(t / 1.5, 1.0) ** 2 * np.exp(-0.4 * np.maximum(t - 0.6 * duration, 0.0))
    ag *= envelope
    ag = sosfiltfilt(butter(8, CUTOFF, fs=FINE, output="sos"), ag)
    ag *= 0.3 * G / np.abs(ag).max()
    return GroundMotion(ag, 1 / FINE, f"synthetic, low-passed at {CUTOFF:g} Hz")


def coarse(fine: GroundMotion, rate: float) -> GroundMotion:
    step = int(round(FINE / rate))
    return GroundMotion(fine.ag[::step].copy(), step / FINE, f"{fine.name}, {rate:g} Hz")


def truth(sim: Simulator, building: Building, fine: GroundMotion) -> dict:
    """The response to the fine-rate signal (cubic at 2000 Hz, internal step 1/8000 s)."""
    return sim.run(building, fine, hmax=1 / (4 * FINE), input="not-a-knot")


def rms_error(y: np.ndarray, ref: np.ndarray) -> float:
    return float(np.max(np.sqrt(np.mean((y - ref) ** 2, axis=0)) / np.sqrt(np.mean(ref ** 2, axis=0))))


def response_table(buildings: dict[str, Building], fine: GroundMotion) -> None:
    print(f"\nresponse error against the truth (largest relative RMS over a[1..5], {fine.duration:g} s)")
    print("| building | rate | " + " | ".join(FORMS) + " |")
    print("|---|---|" + "---|" * len(FORMS))
    with Simulator(5, outputs=CHANNELS) as sim:
        for name, b in buildings.items():
            full = truth(sim, b, fine)
            # the truth's own error: the same at 2000 Hz with linear input and a coarser step
            check = sim.run(b, fine, hmax=1 / (2 * FINE), input="linear")
            print(f"| {name} | {FINE:g} Hz (truth's own error) | {rms_error(check.values, full.values):.1e} |")
            for rate in RATES:
                rec = coarse(fine, rate)
                ref = full.values[::int(round(FINE / rate))]
                errs = [rms_error(sim.run(b, rec, input=form).values, ref) for form in FORMS]
                print(f"| {name} | {rate:g} Hz | " + " | ".join(f"{e:.1e}" for e in errs) + " |")


def bias_table(truth_building: Building, fine: GroundMotion) -> None:
    print(f"\nbias of noise-free identification (14 parameters, {truth_building.levels} levels, "
          f"{fine.duration:g} s) against the standard error at 5 % noise, in %")
    with Simulator(5, outputs=CHANNELS) as sim:
        full = truth(sim, truth_building, fine)
    true = np.array([truth_building.parameters()[n] for n in PAPER_PARAMETERS])
    names = [n for n in PAPER_PARAMETERS if n[0] in "kc"]
    print("| rate | input | " + " | ".join(names) + " | max |bias|/std |")
    print("|---|---|" + "---|" * (len(names) + 1))
    for rate in RATES:
        rec = coarse(fine, rate)
        data = {c: full[c][::int(round(FINE / rate))] for c in CHANNELS}
        start = initial_guess(truth_building, np.random.default_rng(1))
        noisy = add_noise(data, 0.05, np.random.default_rng(2))
        std = identify(Problem.create(start, rec, noisy, PAPER_PARAMETERS), Options(input="not-a-knot")).std
        rel_std = std / true
        for form in FORMS:
            res = identify(Problem.create(start, rec, data, PAPER_PARAMETERS), Options(input=form))
            bias = res.values / true - 1
            cells = [f"{100 * bias[PAPER_PARAMETERS.index(n)]:+.3f}" for n in names]
            ratio = max(abs(bias[PAPER_PARAMETERS.index(n)]) / rel_std[PAPER_PARAMETERS.index(n)] for n in names)
            print(f"| {rate:g} Hz | {form} | " + " | ".join(cells) + f" | {ratio:.2f} |")
        print(f"| {rate:g} Hz | std at 5 % noise | " + " | ".join(
            f"{100 * rel_std[PAPER_PARAMETERS.index(n)]:.3f}" for n in names) + " | |")


def el_centro_table() -> None:
    rec = el_centro(4.0)
    print("\nEl Centro 4 s at 50 Hz: linear against not-a-knot reconstructions of the same samples "
          "(relative RMS of their difference)")
    with Simulator(5, outputs=CHANNELS) as sim:
        for name, b in (("paper", Building.paper()), ("yielding", Building.yielding())):
            lin, cub = sim.run(b, rec, input="linear"), sim.run(b, rec, input="not-a-knot")
            diffs = np.sqrt(np.mean((lin.values - cub.values) ** 2, axis=0)) / np.sqrt(np.mean(cub.values ** 2, axis=0))
            print(f"  {name}: " + ", ".join(f"{c} {100 * d:.2f} %" for c, d in zip(CHANNELS, diffs)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--skip-bias", action="store_true")
    args = ap.parse_args()
    print(f"machine: {platform.machine()}, {platform.python_implementation()} {platform.python_version()}")
    fine = synthetic_motion(args.duration)
    buildings = {"paper": Building.paper(), "yielding": Building.yielding()}
    response_table(buildings, fine)
    el_centro_table()
    if not args.skip_bias:
        bias_table(Building.yielding(), fine)


if __name__ == "__main__":
    main()
