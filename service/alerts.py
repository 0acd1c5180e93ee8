"""Change alerts: a story stiffness that fell, against the structure's first estimate."""

from __future__ import annotations

import numpy as np

from hysid_service.payloads import Config
from hysid_service.store import Store


def stiffness_alerts(store: Store, structure: str, config: Config, estimate: dict) -> list[dict]:
    """Store and return an alert for each k[i] that fell by more than the config's alert_drop of the
    first estimate and outside the 95 % interval of the difference."""
    first = store.first_estimate(structure)
    if first is None or first["id"] == estimate["id"]:
        return []
    alerts = []
    for name, value in estimate["parameters"].items():
        if not name.startswith("k[") or name not in first["parameters"]:
            continue
        ref, sd0, sd1 = first["parameters"][name], first["std"].get(name) or 0.0, estimate["std"].get(name) or 0.0
        drop = (ref - value) / ref
        if drop > config.alert_drop and ref - value > 1.96 * float(np.hypot(sd0, sd1)):
            alert = {"structure": structure, "parameter": name, "reference": ref, "value": value, "drop": drop,
                     "threshold": config.alert_drop, "estimate_id": estimate["id"],
                     "record_ids": estimate["record_ids"]}
            store.add_alert(structure, alert)
            alerts.append(alert)
    return alerts
