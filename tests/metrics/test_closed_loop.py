import numpy as np
import pytest

from momworld.metrics.closed_loop import (Infraction, RouteRecord, ability_scores, comfort,
                                          driving_score, efficiency, success_rate)


def test_driving_score_and_success():
    routes = [
        RouteRecord(100.0, abilities=frozenset({"merging"})),
        RouteRecord(80.0, infractions={Infraction.COLLISION_VEHICLE: 1,
                                       Infraction.RED_LIGHT: 2},
                    abilities=frozenset({"merging", "traffic_signs"})),
        RouteRecord(100.0, off_route=10.0),
    ]
    assert driving_score(routes) == pytest.approx((100 + 80 * 0.6 * 0.7 ** 2 + 90) / 3)
    assert success_rate(routes) == pytest.approx(100 / 3)
    assert ability_scores(routes) == {"merging": 50.0, "traffic_signs": 0.0}


def test_efficiency_and_comfort():
    r = RouteRecord(100.0, ego_speed=np.array([5.0, 10.0, 3.0]),
                    traffic_speed=np.array([10.0, 10.0, 0.0]),
                    comfortable=np.array([True, False, True, True]))
    assert efficiency([r]) == pytest.approx(75.0)
    assert comfort([r]) == pytest.approx(75.0)


def test_bad_record():
    with pytest.raises(ValueError, match="completion"):
        RouteRecord(120.0)


def test_route_completion_and_infractions_per_km():
    from momworld.metrics.closed_loop import infractions_per_km, route_completion

    routes = [RouteRecord(100.0, infractions={Infraction.RED_LIGHT: 1}, driven_km=0.5),
              RouteRecord(50.0, infractions={Infraction.RED_LIGHT: 2,
                                             Infraction.COLLISION_VEHICLE: 1}, driven_km=1.0)]
    assert route_completion(routes) == pytest.approx(75.0)
    per_km = infractions_per_km(routes)
    assert per_km[Infraction.RED_LIGHT] == pytest.approx(2.0)
    assert per_km[Infraction.COLLISION_VEHICLE] == pytest.approx(1 / 1.5)
    assert per_km[Infraction.STOP_SIGN] == 0.0
    assert np.isnan(infractions_per_km([RouteRecord(0.0)])[Infraction.RED_LIGHT])
