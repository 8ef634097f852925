"""What each scripted event did to a drive, and the per-event-type table of a run.

Per fired event (`event_outcomes`, from the drive's event log): the minimum time to
collision (`sim.collisions.time_to_collision`: ego and agents moved on at constant velocity,
agents ahead of a moving ego, checked every 0.1 s up to `TTC_HORIZON`, capped there) over the
`EVENT_WINDOW` seconds from the event's start, whether the ego collided in that window (any
collision, and at fault by the infraction checks' rule), and whether it was a near miss: a
minimum TTC under `NEAR_MISS_TTC` without a collision in the window. The bound is nuPlan's
time-to-collision bound (0.95 s) rounded to 1 s.

Per event type (`per_event_type`, over the routes where an event of that type fired): routes,
routes that hold one (`held`: a drive that ends before the trigger leaves it pending), events
fired / skipped, and for Driving Score, success, collision, near miss (% of routes)
and minimum TTC the mean over routes with a percentile bootstrap 95 % interval over routes
(`sim.bootstrap`, seeded).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from momworld.sim.bootstrap import bootstrap_ratio
from momworld.sim.collisions import time_to_collision
from momworld.sim.drive_log import DriveLog
from momworld.sim.events import COLLISIONS, Event
from momworld.sim.log_geometry import DriveGeometry

__all__ = ["EVENT_WINDOW", "NEAR_MISS_TTC", "TTC_HORIZON", "event_markdown", "event_outcomes",
           "per_event_type"]

EVENT_WINDOW = 10.0  # s after an event's start in which its outcome is read
NEAR_MISS_TTC = 1.0  # s
TTC_HORIZON = 3.0  # s, the longest time to collision looked for
TTC_STEP = 0.1
FIRED = ("active", "done")
_METRICS = ("driving_score", "success_rate", "collision_rate", "near_miss_rate", "min_ttc_s")


def event_outcomes(log: DriveLog, geo: DriveGeometry, events: Sequence[dict],
                   infractions: Sequence[Event | dict]) -> list[dict]:
    """The drive's event log (`ScenarioExecutor.log` entries) and its infractions (`Event`s or
    their dicts, as `DriveScore.events`) -> the event log with, for each fired event,
    `min_ttc_s`, `collision`, `at_fault_collision` and `near_miss` (see the module docstring);
    events that never fired are returned as they are."""
    if not events:
        return []
    dt = log.scene.dt
    times = TTC_STEP * np.arange(1, int(round(TTC_HORIZON / TTC_STEP)) + 1)
    ttc = np.minimum(time_to_collision(log, geo, times), TTC_HORIZON)  # (S,)
    kinds = {k.value for k in COLLISIONS}
    hits = [e if isinstance(e, dict) else e.to_dict() for e in infractions]
    hits = [e for e in hits if e["kind"] in kinds]
    out = []
    for event in events:
        event = dict(event)
        if event.get("state") in FIRED:
            first = int(round(float(event.get("start", 0.0)) / dt))
            last = first + int(round(EVENT_WINDOW / dt))
            window = ttc[first:last + 1]
            inside = [e for e in hits if first <= e["step"] <= last]
            event["min_ttc_s"] = float(window.min()) if window.size else TTC_HORIZON
            event["collision"] = bool(inside)
            event["at_fault_collision"] = any(e["at_fault"] for e in inside)
            event["near_miss"] = event["min_ttc_s"] < NEAR_MISS_TTC and not inside
        out.append(event)
    return out


def per_event_type(results: Sequence[dict], samples: int = 1000, seed: int = 0
                   ) -> dict[str, dict]:
    """Per event type over the scored routes where one fired (see the module docstring):
    routes, held, fired, skipped, collisions (count), near_misses (count), and per metric of
    `_METRICS` its mean and `<metric>_ci` [lo, hi]."""
    rows: dict[str, dict] = {}
    for r in results:
        score = r.get("score")
        if not score:
            continue
        for kind in sorted({e["type"] for e in r.get("events", [])}):
            mine = [e for e in r["events"] if e["type"] == kind]
            row = rows.setdefault(kind, {"routes": 0, "held": 0, "fired": 0, "skipped": 0,
                                         "collisions": 0, "near_misses": 0,
                                         "_values": {m: [] for m in _METRICS}})
            row["held"] += 1
            fired = [e for e in mine if e["state"] in FIRED]
            row["fired"] += len(fired)
            row["skipped"] += sum(e["state"] == "skipped" for e in mine)
            if not fired:
                continue
            row["routes"] += 1
            row["collisions"] += sum(int(score.get("infractions", {}).get(k.value, 0))
                                     for k in COLLISIONS)
            row["near_misses"] += sum(bool(e.get("near_miss")) for e in fired)
            values = row["_values"]
            values["driving_score"].append(score.get("driving_score") or 0.0)
            values["success_rate"].append(100.0 * bool(score.get("success")))
            values["collision_rate"].append(100.0 * any(e.get("collision") for e in fired))
            values["near_miss_rate"].append(100.0 * any(e.get("near_miss") for e in fired))
            ttc = [e["min_ttc_s"] for e in fired if e.get("min_ttc_s") is not None]
            values["min_ttc_s"].append(min(ttc) if ttc else float("nan"))
    for row in rows.values():
        for name, values in row.pop("_values").items():
            v = np.asarray(values, np.float64)
            v = v[np.isfinite(v)]
            est = bootstrap_ratio(v, np.ones(len(v)), samples, seed)
            finite = all(np.isfinite([est.mean, est.lo, est.hi]))
            row[name] = float(est.mean) if v.size else None
            row[f"{name}_ci"] = [float(est.lo), float(est.hi)] if v.size and finite else None
    return rows


def _cell(row: dict, name: str, digits: int) -> str:
    if row.get(name) is None:
        return "-"
    ci = row.get(f"{name}_ci")
    text = f"{row[name]:.{digits}f}"
    return text + (f" [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]" if ci else "")


def event_markdown(rows: dict[str, dict]) -> str:
    """The per-event-type table (markdown), means with their 95 % bootstrap intervals."""
    if not rows:
        return ""
    text = ("\nPer event type: routes where it fired; mean [95 % bootstrap CI over those routes]."
            f" Near miss: minimum TTC under {NEAR_MISS_TTC:g} s within {EVENT_WINDOW:g} s of the"
            f" event's start, without a collision; TTC capped at {TTC_HORIZON:g} s.\n\n"
            "| event type | routes | fired | skipped | Driving Score | success % | "
            "collision % | near miss % | min TTC s |\n|---|---:|---:|---:|---:|---:|---:|---:|"
            "---:|\n")
    for kind, row in rows.items():
        text += (f"| {kind} | {row['routes']} | {row['fired']} | {row['skipped']} | "
                 f"{_cell(row, 'driving_score', 1)} | {_cell(row, 'success_rate', 1)} | "
                 f"{_cell(row, 'collision_rate', 1)} | {_cell(row, 'near_miss_rate', 1)} | "
                 f"{_cell(row, 'min_ttc_s', 2)} |\n")
    return text
