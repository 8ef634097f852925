"""Near misses of scripted events: time to collision on scripted drives, each event's outcome
in its window, and the per-event-type table with bootstrap intervals."""

from __future__ import annotations

import numpy as np
import pytest

from drive_factories import agent, constant_speed, drive_log, stop_at
from momworld.sim.collisions import time_to_collision, ttc_violations
from momworld.sim.event_outcomes import (NEAR_MISS_TTC, TTC_HORIZON, event_markdown,
                                         event_outcomes, per_event_type)
from momworld.sim.infractions import detect_infractions
from momworld.sim.log_geometry import drive_geometry

GRID = 0.1 * np.arange(1, 31)


def _parked_ahead(ego_xy):
    return drive_log(ego_xy, [agent(constant_speed(0.0, 10.0, x0=60.0))])


def test_time_to_collision_of_a_car_driving_at_a_parked_one():
    # boxes touch when the centres are 4.55 m apart: ego at x = 55.45, at 10 m/s t = 5.545 s
    ttc = time_to_collision(_parked_ahead(constant_speed(10.0, 10.0)), None, GRID)
    assert ttc[30] == pytest.approx(2.6) and ttc[40] == pytest.approx(1.6)
    assert np.isinf(ttc[:26]).all()  # beyond the 3 s looked for
    assert np.isinf(ttc[56:]).all()  # touching already: a collision, not a TTC
    np.testing.assert_array_equal(np.isfinite(time_to_collision(_parked_ahead(
        constant_speed(10.0, 10.0)))), ttc_violations(_parked_ahead(constant_speed(10.0, 10.0))))


def _outcomes(log, events):
    geo = drive_geometry(log.scene)
    return event_outcomes(log, geo, events, detect_infractions(log, geo))


def test_a_hard_stop_short_of_the_car_is_a_near_miss_and_a_crash_is_not():
    event = {"type": "stopped_vehicle", "state": "done", "start": 2.0, "vehicle": "adv0",
             "note": ""}
    late = dict(event, start=8.0)  # after the ego stands: nothing close in its window
    skipped = dict(event, state="skipped", note="no lane")
    close, after, untouched = _outcomes(_parked_ahead(stop_at(54.0, 10.0, 10.0, 7.0)),
                                        [event, late, skipped])
    assert close["min_ttc_s"] == pytest.approx(0.7) and close["min_ttc_s"] < NEAR_MISS_TTC
    assert close["near_miss"] and not close["collision"]
    assert after["min_ttc_s"] == TTC_HORIZON and not after["near_miss"]
    assert untouched == skipped
    crash, = _outcomes(_parked_ahead(constant_speed(10.0, 10.0)), [event])
    assert crash["collision"] and crash["at_fault_collision"] and not crash["near_miss"]
    relaxed, = _outcomes(_parked_ahead(stop_at(50.0, 10.0, 10.0, 3.0)), [event])
    assert relaxed["min_ttc_s"] == pytest.approx(2.0) and not relaxed["near_miss"]


def _route(ds, success, near, ttc, collisions=0, kind="lead_brake", state="done"):
    return {"score": {"driving_score": ds, "success": success,
                      "infractions": {"collision_vehicle": collisions}},
            "events": [{"type": kind, "state": state, "start": 1.0, "near_miss": near,
                        "collision": collisions > 0, "min_ttc_s": ttc}]}


def test_the_per_event_type_table_has_means_and_intervals():
    results = [_route(100.0, True, False, 3.0), _route(60.0, False, True, 0.5),
               _route(0.0, False, False, 0.1, collisions=1),
               _route(50.0, False, False, 2.0, kind="cut_in", state="skipped"),
               {"score": None, "events": []}]
    rows = per_event_type(results, samples=200)
    row = rows["lead_brake"]
    assert (row["routes"], row["fired"], row["collisions"], row["near_misses"]) == (3, 3, 1, 1)
    assert row["driving_score"] == pytest.approx(160.0 / 3)
    assert row["near_miss_rate"] == pytest.approx(100.0 / 3)
    assert row["collision_rate"] == pytest.approx(100.0 / 3)
    assert row["min_ttc_s"] == pytest.approx(3.6 / 3)
    lo, hi = row["driving_score_ci"]
    assert 0.0 <= lo < row["driving_score"] < hi <= 100.0
    assert rows["cut_in"]["routes"] == 0 and rows["cut_in"]["skipped"] == 1
    assert rows["cut_in"]["driving_score"] is None
    text = event_markdown(rows)
    assert "| lead_brake | 3 | 3 | 0 | 53.3 [" in text and "| cut_in | 0 | 0 | 1 | - |" in text
    assert per_event_type(results, samples=200) == rows  # seeded
