"""Change alerts: what the stiffness-loss test (a CUSUM of the innovations, hysid.sequential) reports."""

from __future__ import annotations

from hysid.estimate import Estimate


def alert_payloads(structure: str, estimate: Estimate) -> list[dict]:
    """The alert publications of an estimate: one per parameter whose CUSUM crossed its threshold, with
    before and after (95 % intervals), the change, the statistic, its threshold, the test and the records.
    The estimate's id is added when it is committed."""
    return [dict(alarm, structure=structure, false_alarm_rate=estimate.alert_rate) for alarm in estimate.alerts]
