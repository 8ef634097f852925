"""How a frame the simulation cannot go on from ends the drive (`sim.drive._done_frame`)."""

from momworld.sim.drive import _done_frame
from momworld.sim.drive_log import Termination
from momworld.sim.simulation import EgoState, Frame

EGO = EgoState(10.0, 2.0, 0.3, 6.0)


def _end(reason: str):
    return _done_frame(None, None, Frame(7, 0.7, EGO, True, reason))


def test_sumo_refusing_to_place_the_ego_on_its_route_is_off_route():
    # libsumo's words when moveToXY finds none of the route's lanes within its radius
    term, why = _end("sim_error: Could not map vehicle 'ego', distance to road is 15.17.")
    assert term == Termination.OFF_ROUTE
    assert why.startswith("SUMO cannot place the ego on its route") and "15.17" in why


def test_other_refusals_stay_simulator_errors_and_keep_their_reason():
    assert _end("sim_error: Vehicle 'ego' is not known.") == (
        Termination.SIM_ERROR, "sim_error: Vehicle 'ego' is not known.")
    assert _end("teleport")[0] == Termination.BLOCKED
    assert _end("arrived")[0] == Termination.COMPLETED
