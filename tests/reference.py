"""The tests' independent model of the same equations: hysid.reference (scipy DOP853, with ag reconstructed
between samples by scipy's not-a-knot cubic spline, hysid's default, linearly, or any continuous function
of time), written from ../shared/DESIGN.md without the FMU's code, so that agreement means something.

The integrator lives in the library because hysid.departures builds data beside the model on it; this
module keeps the names the tests and benchmarks import.
"""

from __future__ import annotations

from hysid.reference import reference_response, relative_rms, story_rates

__all__ = ["reference_response", "relative_rms", "story_rates"]
