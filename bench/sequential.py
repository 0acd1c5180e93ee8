"""Sequential study: records of one building folded one at a time (the paper's building, 14 parameters,
4 s Kanai-Tajimi ground motions of 0.3 g, each record its own earthquake, 5 % noise).

A. Accumulation (forgetting 0), `--sequences` sequences of `--records` records, each started from a
   prior that the start is drawn from (as in bench/monte_carlo.py): after n records the posterior std
   of each determined parameter against std(1 record)/sqrt(n) (with the prior counted once: the prior
   precision plus n times what one record adds, averaged over the records fitted alone), against the
   precision sum of the records fitted alone, and against the stacked fit of all the records at once
   (the two agree to first order). Determined: one record's median data share >= 0.5. Records are
   folded in blocks of hysid.sequential.BLOCK. Coverage of the 95 % intervals and RMS z at every record.
B. Change: default forgetting and alert rate; k[2] loses 1 % from record 11 on, `--change-runs` runs:
   the record each alert comes at (asked: within 3 records).
C. False alarms: `--null-records` records of unchanged buildings (sequences of 50): alarms per record
   (asked: at most 1 %).

Each sequence draws its own prior (start) once for all its records, so coverage over a few sequences
is dominated by a few draws: 10 sequences by default.

usage: python bench/sequential.py [--sequences 10] [--records 20] [--change-runs 5] [--null-records 200]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from hysid import Building, Simulator
from hysid.identification import Options, identify
from hysid.problem import PAPER_PARAMETERS, Prior, Problem, add_noise
from hysid.sequential import Monitor, MonitorSettings, cusum_threshold
from hysid.synthetic import kanai_tajimi
from hysid_service.payloads import ALERT_RATE, FORGETTING

sys.path.insert(0, __file__.rsplit("/", 1)[0])
from monte_carlo import draw_start  # noqa: E402

CHANNELS = [f"a[{i}]" for i in range(1, 6)]
NAMES = PAPER_PARAMETERS
#: the CUSUM's threshold for the stiffnesses at the service's alert rate
THRESHOLD = cusum_threshold(ALERT_RATE, sum(n.startswith("k[") for n in NAMES))


def records(truth: Building, count: int, rng: np.random.Generator, sim: Simulator, loss: tuple | None = None):
    """`count` records of `truth` (k[story] x (1 - fraction) from record `first` on when `loss` = (story,
    fraction, first)), 5 % noise."""
    out = []
    for j in range(1, count + 1):
        b = truth
        if loss and j >= loss[2]:
            b = truth.with_values({f"k[{loss[0]}]": truth.parameters()[f"k[{loss[0]}]"] * (1 - loss[1])})
        rec = kanai_tajimi(4.0, 0.02, rng)
        r = sim.run(b, rec)
        out.append((rec, add_noise({c: r[c] for c in CHANNELS}, 0.05, rng)))
    return out


def start_and_prior(truth: Building, rng: np.random.Generator) -> tuple[Building, Prior]:
    true = np.array([truth.parameters()[n] for n in NAMES])
    template = Problem.create(truth, kanai_tajimi(1.0, 0.02, rng), {"a[1]": np.ones(51)}, NAMES)
    lo = np.array([template.bounds[n][0] for n in NAMES])
    hi = np.array([template.bounds[n][1] for n in NAMES])
    start = draw_start(true, 0.3 * np.abs(true), lo, hi, rng)
    return truth.with_values(dict(zip(NAMES, start))), Prior.independent(NAMES, start, 0.3 * np.abs(true))


def fold_all(design, prior0, recs, forgetting, alert_rate, opts, sim):
    settings = MonitorSettings(prior=prior0, forgetting=forgetting, alert_rate=alert_rate, options=opts)
    monitor = Monitor(design, NAMES, settings, simulator=sim)
    return [monitor.add(f"r{j}", rec, meas) for j, (rec, meas) in enumerate(recs, 1)]


def part_a(sequences: int, count: int, opts: Options) -> bool:
    if sequences <= 0:
        return True
    truth = Building.paper()
    true = np.array([truth.parameters()[n] for n in NAMES])
    rng = np.random.default_rng(11)
    ratio_lit, ratio_sum, batch_ratio, cover, z, shares = [], [], [], [], [], []
    t0 = time.perf_counter()
    with Simulator(5, outputs=CHANNELS) as sim:
        for _ in range(sequences):
            design, prior0 = start_and_prior(truth, rng)
            recs = records(truth, count, rng, sim)
            ups = fold_all(design, prior0, recs, 0.0, 1e-12, opts, sim)  # no alarm
            std = np.array([u.result.std for u in ups])
            single = []
            for rec, meas in recs:
                res = identify(Problem.create(design, rec, meas, NAMES, prior=prior0), opts)
                single.append(res.std)
                shares.append(res.data_share)
            single = np.array(single)
            batch = identify(Problem.create(design, [r for r, _ in recs], [m for _, m in recs], NAMES,
                                            prior=prior0), opts)
            # what one record adds to the prior's precision; n records add n times the mean of that
            prec0 = 1 / prior0.std ** 2
            gain = single ** -2.0 - prec0
            n = np.arange(1, count + 1)[:, None]
            ratio_lit.append(std * np.sqrt(prec0 + n * gain.mean(axis=0)))
            ratio_sum.append(std * np.sqrt(prec0 + np.cumsum(gain, axis=0)))
            batch_ratio.append(std[-1] / batch.std)
            for u in ups:
                lohi = np.array([u.result.interval(nm) for nm in NAMES])
                cover.append((lohi[:, 0] <= true) & (true <= lohi[:, 1]))
                z.append((u.result.values - true) / u.result.std)
    # determined: the data of one record carry at least half of what is known of it (median data share)
    determined = np.median(np.array(shares), axis=0) >= 0.5
    ratio_lit, ratio_sum = np.array(ratio_lit), np.array(ratio_sum)
    cover, z = np.array(cover).reshape(sequences, count, -1), np.array(z).reshape(sequences, count, -1)
    print(f"A. {sequences} sequences of {count} records, forgetting 0 ({time.perf_counter() - t0:.0f} s); determined "
          f"(median data share of one record >= 0.5): {', '.join(np.array(NAMES)[determined])}")
    print("std_1/sqrt(n) with a prior: (1/std_prior^2 + n (1/std_1^2 - 1/std_prior^2))^-1/2, std_1 from each record "
          "fitted alone, averaged as precisions; the precision sum uses the records' own")
    print("| record n | std_n / (std_1 / sqrt n), range over determined | std_n / precision sum, range | coverage | "
          "RMS z |")
    print("|---|---|---|---|---|")
    worst_lit = 0.0
    for j in range(count):
        lit = ratio_lit[:, j][:, determined]
        ps = ratio_sum[:, j][:, determined]
        dev = np.abs(np.median(lit, axis=0) - 1).max()
        if j > 0:  # after one record the ratio only says how the first record compares with the average one
            worst_lit = max(worst_lit, dev)
        print(f"| {j + 1} | {np.median(lit, axis=0).min():.2f}-{np.median(lit, axis=0).max():.2f} | "
              f"{np.median(ps, axis=0).min():.2f}-{np.median(ps, axis=0).max():.2f} | "
              f"{cover[:, j].mean() * 100:.0f} % | {np.sqrt(np.mean(z[:, j] ** 2)):.2f} |")
    b = np.array(batch_ratio)[:, determined]
    print(f"sequential std after {count} records / stacked fit's std, determined parameters: "
          f"{b.min():.2f}-{b.max():.2f}")
    print("at the last record, std_n / (std_1 / sqrt n) per determined parameter (median over sequences): " +
          ", ".join(f"{n} {v:.2f}" for n, v in zip(np.array(NAMES)[determined],
                                                   np.median(ratio_lit[:, -1][:, determined], axis=0))))
    print("RMS z per parameter over all records: " + ", ".join(
        f"{n} {v:.2f}" for n, v in zip(NAMES, np.sqrt(np.mean(z ** 2, axis=(0, 1))))))
    per_param = cover.mean(axis=(0, 1))
    print("coverage per parameter over all records: " + ", ".join(f"{n} {c * 100:.0f} %" for n, c in
                                                                  zip(NAMES, per_param)))
    ok_std = worst_lit <= 0.25
    ok_cover = bool(np.all(cover.mean(axis=(0, 2)) >= 0.88))
    print(f"median std_n within 25 % of std_1/sqrt(n) for every determined parameter and n >= 2: "
          f"{'PASS' if ok_std else 'FAIL'} (worst {worst_lit * 100:.0f} %)")
    print(f"coverage >= 88 % at every record: {'PASS' if ok_cover else 'FAIL'} "
          f"(lowest {cover.mean(axis=(0, 2)).min() * 100:.0f} %)")
    return ok_std and ok_cover


def part_b(runs: int, opts: Options) -> bool:
    if runs <= 0:
        return True
    truth = Building.paper()
    rng = np.random.default_rng(12)
    threshold = THRESHOLD
    found, false = [], 0
    t0 = time.perf_counter()
    with Simulator(5, outputs=CHANNELS) as sim:
        for _ in range(runs):
            design, prior0 = start_and_prior(truth, rng)
            ups = fold_all(design, prior0, records(truth, 16, rng, sim, loss=(2, 0.01, 11)), FORGETTING, ALERT_RATE,
                           opts, sim)
            at = [j for j, u in enumerate(ups, 1) for a in u.alarms if a.parameter == "k[2]" and j >= 11]
            false += sum(1 for j, u in enumerate(ups, 1) for a in u.alarms if a.parameter != "k[2]" or j < 11)
            found.append(at[0] if at else None)
    print(f"\nB. k[2] loses 1 % from record 11, forgetting {FORGETTING:g}, alert rate {ALERT_RATE:g} (h = "
          f"{threshold:.2f}), {runs} runs ({time.perf_counter() - t0:.0f} s): alert at records {found}; "
          f"other alarms {false}")
    ok = all(f is not None and f <= 13 for f in found)
    print(f"alert within 3 records of the loss in every run: {'PASS' if ok else 'FAIL'}")
    return ok


def part_c(count: int, opts: Options) -> bool:
    if count <= 0:
        return True
    truth = Building.paper()
    rng = np.random.default_rng(13)
    alarms, done, heterogeneous = 0, 0, 0
    t0 = time.perf_counter()
    with Simulator(5, outputs=CHANNELS) as sim:
        while done < count:
            n = min(50, count - done)
            design, prior0 = start_and_prior(truth, rng)
            ups = fold_all(design, prior0, records(truth, n, rng, sim), FORGETTING, ALERT_RATE, opts, sim)
            alarms += sum(len(u.alarms) for u in ups)
            found = next((u.posterior.heterogeneous for u in ups if u.posterior and u.posterior.heterogeneous), None)
            heterogeneous += found is not None
            done += n
    print(f"\nC. {count} records of unchanged buildings ({time.perf_counter() - t0:.0f} s): {alarms} false alarms "
          f"({alarms / count * 100:.1f} % of records); sequences whose white records were found to disagree beyond "
          f"their noise (hysid.sequential.heterogeneity_found): {heterogeneous}")
    ok = alarms <= 0.01 * count
    print(f"false alarms at most 1 % of records: {'PASS' if ok else 'FAIL'}")
    return ok


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sequences", type=int, default=10)
    ap.add_argument("--records", type=int, default=20)
    ap.add_argument("--change-runs", type=int, default=5)
    ap.add_argument("--null-records", type=int, default=200)
    ap.add_argument("--workers", type=int, default=1)
    args = ap.parse_args()
    opts = Options(workers=args.workers)
    ok = part_a(args.sequences, args.records, opts)
    ok &= part_b(args.change_runs, opts)
    ok &= part_c(args.null_records, opts)
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
