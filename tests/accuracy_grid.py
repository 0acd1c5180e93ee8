"""The accuracy grid of co-simulation's step control (issue 16): buildings and records across the domain
a user can give, each case run by the FMU at its default settings and by the independent DOP853 model
(tests/reference.py), the two compared on every floor acceleration.

Factors: beta + gamma from 1 to 1e5 m^-n, gamma = beta or gamma = -beta/2 (both signs within the
Bouc-Wen stable range beta + gamma > 0, beta - gamma >= 0), n from 1 to 5, alpha from 0.02 to 1 (the
isolator's; a building of 8 levels has a second Bouc-Wen story), peak ground acceleration 0.05 to
1.5 g, El Centro 1940 NS, a Kanai-Tajimi record and a Schroeder multisine, N = 1, 5, 8 levels. `CASES`
covers every pair of levels of any two factors (a covering array, built greedily and deterministically)
and adds the stiffest corners (n = 1 and 1.5 at beta + gamma = 1e5 and 1.5 g); `QUICK` is the share the
default test suite runs.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from functools import cache

import numpy as np
from reference import reference_response, relative_rms

from hysid import Building, GroundMotion, el_centro
from hysid.records import G
from hysid.synthetic import kanai_tajimi

DURATION = 4.0
FACTORS = {
    "sum": (1.0, 1e2, 1e3, 1e4, 1e5),  # beta + gamma [m^-n]
    "gamma": ("+", "-"),  # gamma = beta, or gamma = -beta / 2
    "n": (1.0, 1.5, 2.0, 3.0, 5.0),
    "alpha": (0.02, 0.2, 1.0),
    "pga": (0.05, 0.3, 1.5),  # [g]
    "record": ("El Centro", "Kanai-Tajimi", "multisine"),
    "levels": (1, 5, 8),
}


@dataclass(frozen=True)
class Case:
    """One point of the grid: the isolator's Bouc-Wen law, the building, the record."""

    sum: float
    gamma: str
    n: float
    alpha: float
    pga: float
    record: str
    levels: int

    @property
    def name(self) -> str:
        return (f"N{self.levels} {self.record} {self.pga:g}g alpha{self.alpha:g} n{self.n:g} "
                f"b+g{self.sum:g}{self.gamma}")

    def building(self) -> Building:
        """The paper's building with the case's isolator (story 1); with 8 levels story 4 yields too."""
        b = Building.paper(self.levels)
        beta, gamma = (self.sum / 2, self.sum / 2) if self.gamma == "+" else (2 * self.sum, -self.sum)
        b.alpha[0], b.beta[0], b.gamma[0], b.n[0] = self.alpha, beta, gamma, self.n
        if self.levels == 8:
            b.alpha[3], b.beta[3], b.gamma[3], b.n[3] = 0.5, 3000.0, 1000.0, 2.0
        return b

    def ground_motion(self) -> GroundMotion:
        return ground_motion(self.record, self.pga)


@cache
def ground_motion(record: str, pga: float) -> GroundMotion:
    """The record of the grid scaled to a peak of `pga` g: El Centro's first 4 s (50 Hz), a firm-soil
    Kanai-Tajimi record (50 Hz, seed 16), or 40 Schroeder-phased tones from 0.5 to 20 Hz (100 Hz)."""
    if record == "El Centro":
        base = el_centro(DURATION)
    elif record == "Kanai-Tajimi":
        base = kanai_tajimi(DURATION, 0.02, np.random.default_rng(16), name="Kanai-Tajimi")
    else:
        f = np.linspace(0.5, 20.0, 40)
        t = np.arange(int(round(DURATION / 0.01)) + 1) * 0.01
        phase = -np.pi * np.arange(1, f.size + 1) ** 2 / f.size
        ag = np.sin(2 * np.pi * np.outer(t, f) + phase).sum(axis=1)
        base = GroundMotion(ag, 0.01, "multisine")
    return base.scaled(pga * G / np.abs(base.ag).max())


def covering(factors: dict[str, tuple]) -> list[dict]:
    """Points that hold every pair of levels of any two factors: each new point the one (among the
    candidates that vary one factor of the best row) covering most pairs not yet held; deterministic."""
    names = list(factors)
    missing = {(a, x, b, y) for a, b in itertools.combinations(names, 2) for x in factors[a] for y in factors[b]}
    rows = []

    def pairs(row: dict) -> set:
        return {(a, row[a], b, row[b]) for a, b in itertools.combinations(names, 2)} & missing

    while missing:
        a, x, b, y = min(missing, key=repr)  # start from a pair still missing
        row = {name: factors[name][0] for name in names} | {a: x, b: y}
        improved = True
        while improved:  # change one free factor at a time while it covers more
            improved = False
            for name in names:
                if name in (a, b):
                    continue
                best = max(factors[name], key=lambda v: (len(pairs(row | {name: v})), -factors[name].index(v)))
                if len(pairs(row | {name: best})) > len(pairs(row)):
                    row[name], improved = best, True
        missing -= pairs(row)
        rows.append(row)
    return rows


STIFF_CORNERS = [dict(sum=1e5, gamma=g, n=n, alpha=0.02, pga=1.5, record="El Centro", levels=5)
                 for n in (1.0, 1.5) for g in ("+", "-")]
CASES = [Case(**row) for row in covering(FACTORS) + STIFF_CORNERS]
#: the default suite's share: the paper-like building at 0.3 g, the hardest quick corners, every record
QUICK = [Case(1e4, "+", 1.0, 0.2, 0.3, "El Centro", 5), Case(1e4, "-", 1.0, 0.02, 1.5, "Kanai-Tajimi", 1),
         Case(1e3, "+", 1.5, 0.02, 1.5, "multisine", 1), Case(1e2, "-", 5.0, 0.2, 0.05, "El Centro", 8)]


def as_params(building: Building) -> dict[str, np.ndarray]:
    return {k: np.asarray(v, float) for k, v in building.to_dict().items()}


def reference(case: Case) -> dict:
    """The independent model's response (DOP853, rtol 1e-11, restarted at samples and kinks)."""
    record = case.ground_motion()
    return reference_response(as_params(case.building()), record.ag, record.dt, rtol=1e-11, atol=1e-16,
                              kinks=True)


def error(accelerations: np.ndarray, ref: dict) -> float:
    """The largest relative RMS error over the floor accelerations."""
    return max(relative_rms(accelerations[:, i], ref["a"][:, i]) for i in range(accelerations.shape[1]))
