"""Synthetic ground motions for studies and demos: Kanai-Tajimi filtered white noise under an envelope."""

from __future__ import annotations

import numpy as np
from scipy import signal

from hysid.records import G, GroundMotion


def kanai_tajimi(duration: float, dt: float, rng: np.random.Generator, pga_g: float = 0.3,
                 frequency: float = 2.5, damping: float = 0.6, rise: float = 0.5, name: str = "") -> GroundMotion:
    """A ground acceleration record: white noise through the Kanai-Tajimi soil filter (ground frequency
    `frequency` [Hz], damping `damping`: firm soil by default), under a trapezoidal envelope that rises
    and decays over `rise` s, scaled to a peak of `pga_g` g. Each seed of `rng` is its own earthquake."""
    n = int(round(duration / dt)) + 1
    w = 2 * np.pi * frequency
    # exact zero-order-hold discretization of the filter (white noise is constant over each sample)
    b, a, _ = signal.cont2discrete(([2 * damping * w, w * w], [1.0, 2 * damping * w, w * w]), dt, method="zoh")
    raw = signal.lfilter(np.ravel(b), np.ravel(a), rng.standard_normal(n))
    t = np.arange(n) * dt
    envelope = np.clip(np.minimum(t / rise, (t[-1] - t) / rise), 0.0, 1.0)
    ag = raw * envelope
    ag *= pga_g * G / np.max(np.abs(ag))
    return GroundMotion(ag, dt, name or f"Kanai-Tajimi {frequency:g} Hz, {pga_g:g} g")
