"""The driving score against CARLA leaderboard 1.0's own rules, one test (or two) per rule.

Each test names the CARLA function it mirrors: ``leaderboard/utils/statistics_manager.py`` of
carla-simulator/leaderboard and ``srunner/scenariomanager/scenarioatomics/atomic_criteria.py`` of
carla-simulator/scenario_runner, both on branch leaderboard-1.0. The expected numbers are worked out
from those rules, not read off this project's code.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from tasks.bus_route import BUS_ROUTE_LANES
from unicve_sim.constants import Semantic
from unicve_sim.metrics import CollisionTracker, InfractionType, RouteMonitor, RouteResult, RouteStatus, summarize
from unicve_sim.metrics.red_light import RedLightMonitor, RouteStopLine
from unicve_sim.metrics.route_lanes import LaneBand, RouteLanes
from unicve_sim.road import Route, TownConfig, build_town
from unicve_sim.road.signals import AMBER, GREEN, RED

T = InfractionType
SAME_LANE = LaneBand(0.0, 1.75, "same")


def _drive(mon, t, s, s_end, d, speed=10.0, dt=0.1):
    """Straight route along x (s = x, d = y) at a constant speed and lateral offset."""
    while s < s_end - 1e-9 and not mon.done:
        t, s = round(t + dt, 9), min(s + speed * dt, s_end)
        mon.update(t, s, d, speed, (s, d), dt)
    return t, s


def _worked_example(bands):
    """A 100 m route driven to the end with the stretch 40..70 m at d = 6 m."""
    mon = RouteMonitor(100.0, (100.0, 0.0), lanes=RouteLanes.uniform(100.0, bands))
    mon.update(0.0, 0.0, 0.0, 10.0, (0.0, 0.0), 0.1)
    t, s = _drive(mon, 0.0, 0.0, 40.0, 0.0)
    t, s = _drive(mon, t, s, 70.0, 6.0)
    _drive(mon, t, s, 100.0, 0.0)
    return mon


# -- route completion: RouteCompletionTest ----------------------------------------------------------
@pytest.mark.parametrize("bands", [
    [SAME_LANE],  # d = 6 m is outside every lane (6 > 1.75 + 1.3)
    [SAME_LANE, LaneBand(3.5, 1.75, "opposite"), LaneBand(7.0, 1.75, "opposite")],  # an opposite lane
])
def test_worked_example_off_the_route_lanes(bands):
    # RouteCompletionTest: RC 100 on completion; OutsideRouteLanesTest: 30 of 100 m outside -> factor 0.70;
    # compute_route_statistics: DS = 100 x 0.70
    mon = _worked_example(bands)
    r = mon.result()
    assert r.status is RouteStatus.COMPLETED
    assert r.route_completion == pytest.approx(100.0)
    assert r.infraction_penalty == pytest.approx(0.70, abs=0.011)  # the stretch's ends fall on 1 m steps
    assert r.driving_score == pytest.approx(70.0, abs=1.1)


def test_worked_example_in_a_same_direction_lane():
    # _is_at_wrong_lane: changing to a lane with the same direction is allowed
    bands = [SAME_LANE, LaneBand(3.5, 1.75, "same"), LaneBand(7.0, 1.75, "same")]
    r = _worked_example(bands).result()
    assert (r.route_completion, r.infraction_penalty, r.driving_score) == (100.0, 1.0, 100.0)


def test_completion_is_100_past_99_percent_within_10_m():
    # RouteCompletionTest.update: > 99 % passed and closer than 10 m to the target -> 100
    mon = RouteMonitor(1000.0, (1000.0, 0.0))
    mon.update(0.0, 0.0, 0.0, 10.0, (0.0, 0.0), 0.1)
    _drive(mon, 0.0, 0.0, 991.0, 0.0)
    assert mon.status is RouteStatus.COMPLETED and mon.route_completion == 100.0


def test_rc_is_the_furthest_point_passed_whatever_the_offset():
    # RouteCompletionTest has no lateral condition; driving back does not lower it
    mon = RouteMonitor(200.0, (200.0, 0.0))
    mon.update(0.0, 0.0, 0.0, 10.0, (0.0, 0.0), 0.1)
    t, s = _drive(mon, 0.0, 0.0, 50.0, 12.0)
    for k in range(20):  # reversing 10 m
        t, s = round(t + 0.1, 9), s - 0.5
        mon.update(t, s, 12.0, 5.0, (s, 12.0), 0.1)
    assert mon.route_completion == pytest.approx(25.0)


# -- off-route driving: OutsideRouteLanesTest ----------------------------------------------------------
def test_outside_is_half_width_plus_1_3_m_from_the_nearest_lane():
    # _is_outside_driving_lanes: distance > lane_width / 2 + ALLOWED_OUT_DISTANCE (1.3)
    lanes = RouteLanes.uniform(50.0, [SAME_LANE])
    assert lanes.classify(10.0, 1.75 + 1.29) == (False, False)
    assert lanes.classify(10.0, -(1.75 + 1.31)) == (True, False)


def test_parking_lane_and_junction_rules():
    # _is_outside_driving_lanes: the nearer of driving and parking lane decides, with its own width;
    # _is_at_wrong_lane: no wrong lane in a junction
    bands = [SAME_LANE, LaneBand(-3.25, 1.5, "parking"), LaneBand(3.5, 1.75, "opposite")]
    lanes = RouteLanes.uniform(100.0, bands, junction_spans=[(40.0, 60.0)])
    assert lanes.classify(10.0, -3.25) == (False, False)  # in the bay
    assert lanes.classify(10.0, -6.2) == (True, False)  # 2.95 m from the bay centre: beyond 1.5 + 1.3
    assert lanes.classify(10.0, 3.5) == (False, True)  # the opposite lane
    assert lanes.classify(50.0, 3.5) == (False, False)  # the opposite lane, in the junction
    # the nearer lane's own width decides: 2.9 m from the driving lane (inside it by 1.75 + 1.3) but
    # 2.6 m from a 1 m wide parking strip, which is nearer: outside
    strip = RouteLanes.uniform(10.0, [SAME_LANE, LaneBand(-5.5, 0.5, "parking")])
    assert strip.classify(5.0, -2.9) == (True, False)


def test_the_town_s_lanes_beside_its_routes():
    # the road network decides: the narrow road's opposite lane is wrong, the boulevard's second
    # forward lane is allowed, the bus bay on west/f0 is a parking lane
    net = build_town(TownConfig())
    narrow = RouteLanes.from_route(Route(net, ("narrow/f0",)))
    assert narrow.classify(100.0, 3.0) == (False, True)
    assert narrow.classify(100.0, -3.0) == (True, False)  # past the kerb-side edge + 1.3 m
    blvd = RouteLanes.from_route(Route(net, ("blvd/f0",)))
    assert blvd.classify(100.0, 3.5) == (False, False)
    assert blvd.classify(100.0, 7.0) == (False, True)
    route = Route(net, BUS_ROUTE_LANES)
    lanes = RouteLanes.from_route(route)
    stop = net.bus_stops["stop_west"]
    s_bay = route.lane_offset(stop.lane) + stop.s_mid
    assert lanes.classify(s_bay, stop.bay_offset) == (False, False)
    assert lanes.classify(s_bay - 40.0, stop.bay_offset) == (True, False)  # no bay there
    assert lanes.in_junction(route.lane_offset(BUS_ROUTE_LANES[1]) + 5.0)


# -- route deviation: InRouteTest ---------------------------------------------------------------------
def test_deviation_at_30_m():
    # InRouteTest: off route unless shortest_distance < offroad_max (30)
    mon = RouteMonitor(500.0, (500.0, 0.0))
    mon.update(0.0, 0.0, 0.0, 5.0, (0.0, 0.0), 0.1)
    mon.update(0.1, 0.5, 29.99, 5.0, (0.5, 29.99), 0.1)
    assert not mon.done
    mon.update(0.2, 1.0, 30.0, 5.0, (1.0, 30.0), 0.1)
    assert mon.status is RouteStatus.DEVIATED and mon.infractions[-1].type is T.ROUTE_DEVIATION


@pytest.mark.parametrize(("d", "unsafe_m", "deviated"), [(16.0, 31.0, True), (16.0, 29.0, False),
                                                         (14.0, 60.0, False)])
def test_deviation_over_30_percent_of_the_route_at_15_m(d, unsafe_m, deviated):
    # InRouteTest: the route advanced while not in the safe band (>= offroad_min = 15 m) over 30 % of it
    mon = RouteMonitor(100.0, (100.0, 0.0))
    mon.update(0.0, 0.0, 0.0, 10.0, (0.0, 0.0), 0.1)
    t, s = _drive(mon, 0.0, 0.0, 10.0, 0.0)
    t, s = _drive(mon, t, s, 10.0 + unsafe_m, d)
    assert (mon.status is RouteStatus.DEVIATED) is deviated
    if deviated:
        assert mon.route_completion == pytest.approx(40.0, abs=1.01)  # the step past 30 % ends it


# -- collisions: CollisionTest ----------------------------------------------------------------------
def test_two_hits_on_one_actor_3_s_apart_at_one_spot_are_one_event():
    # CollisionTest._count_collisions: same id within MAX_ID_TIME (5 s), and within 3 m of a spot
    tr = CollisionTracker([Semantic.VEHICLE], ["car"])
    tr.update(0.0, {0}, (0.0, 0.0))
    tr.update(1.0, set(), (0.5, 0.0))
    tr.update(3.0, {0}, (1.0, 0.0))
    assert len(tr.infractions) == 1


def test_the_same_actor_within_5_s_elsewhere_is_one_event_and_after_5_s_two():
    # CollisionTest.update forgets last_id MAX_ID_TIME after the last counted collision
    tr = CollisionTracker([Semantic.VEHICLE])
    tr.update(0.0, {0}, (0.0, 0.0))
    tr.update(4.0, {0}, (20.0, 0.0))  # 20 m on, 4 s later: the same actor still remembered
    assert len(tr.infractions) == 1
    tr.update(5.5, {0}, (40.0, 0.0))
    assert len(tr.infractions) == 2


def test_scraping_a_wall_for_10_m_is_one_event_every_3_m():
    # CollisionTest: the map layout (id 0) is never last_id; MIN_AREA_OF_COLLISION 3 m, forgotten past 5 m
    tr = CollisionTracker([Semantic.BUILDING], ["wall"], actor_is_layout=[True])
    for k in range(101):  # 10 m at 1 m/s, sampled every 0.1 s
        tr.update(round(0.1 * k, 9), {0}, (round(0.1 * k, 9), 0.0))
    xs = [i.position[0] for i in tr.infractions]
    assert xs == pytest.approx([0.0, 3.1, 6.2, 9.3])  # the first sample more than 3 m from the last spot


def test_a_car_scraped_for_10_s_counts_again_after_5_s_and_5_m():
    # an actor with an id: last_id holds it for MAX_ID_TIME after the hit, then the spot rule alone
    tr = CollisionTracker([Semantic.VEHICLE])
    for k in range(101):
        tr.update(round(0.1 * k, 9), {0}, (round(0.1 * k, 9), 0.0))
    assert [(i.time_s, i.position[0]) for i in tr.infractions] == [(0.0, 0.0), (5.1, 5.1)]
    pressed = CollisionTracker([Semantic.VEHICLE])  # pressed against it at one spot: once
    for k in range(101):
        pressed.update(round(0.1 * k, 9), {0}, (0.0, 0.0))
    assert len(pressed.infractions) == 1


def test_two_actors_hit_at_one_spot_in_one_step_count_once():
    # CollisionTest: the second event of the tick is within 3 m of the spot the first registered
    tr = CollisionTracker([Semantic.VEHICLE, Semantic.PEDESTRIAN])
    assert len(tr.update(0.0, {0, 1}, (0.0, 0.0))) == 1


def test_sidewalk_contact_is_not_a_collision():
    # CollisionTest._count_collisions: 'sidewalk' actors return without an event
    tr = CollisionTracker([Semantic.SIDEWALK], actor_is_layout=[True])
    for k in range(50):
        tr.update(0.1 * k, {0}, (0.5 * k, 0.0))
    assert tr.infractions == ()


# -- red light: RunningRedLightTest ---------------------------------------------------------------------
BUS_HALF_LENGTH = 3.5  # the minibus is 7 m long


def _red_light(centres, states):
    mon = RedLightMonitor([RouteStopLine(50.0, "line", "a")], ("a",), BUS_HALF_LENGTH)
    for k, (c, st) in enumerate(zip(centres, states)):
        mon.update(0.1 * k, c, 0.0, 0.0, 0.0 if k == len(centres) - 1 else 5.0, np.array([st]), (c, 0.0))
    return mon.infractions


def test_entering_on_amber_with_the_rear_crossing_on_red_is_an_infraction():
    # the tail segment (0.8 x extent .. extent + 1 m behind the centre) crosses the line while red
    centres = [44.0, 46.5, 49.0, 51.5, 53.0, 54.0, 56.0]  # the nose (centre + 3.5) crosses at 46.5
    states = [AMBER, AMBER, AMBER, RED, RED, RED, RED]
    got = _red_light(centres, states)
    assert [i.type for i in got] == [T.RED_LIGHT]


def test_stopping_on_red_with_the_nose_over_the_line_is_none():
    centres = [40.0, 44.0, 46.0, 47.5, 47.5, 47.5]  # the nose 1 m past the line
    got = _red_light(centres, [GREEN, AMBER, RED, RED, RED, RED])
    assert got == ()


# -- stop sign: RunningStopTest -------------------------------------------------------------------------
def test_stop_sign_stop_anywhere_while_affected_and_judged_on_leaving():
    mon = RedLightMonitor([RouteStopLine(100.0, "sign", None)], (), BUS_HALF_LENGTH)
    states = np.zeros(0)
    got = []
    for k, (c, v) in enumerate([(70.0, 5.0), (80.0, 5.0), (82.0, 0.0), (90.0, 5.0), (97.0, 5.0), (101.0, 5.0)]):
        got += mon.update(0.1 * k, c, 0.0, 0.0, v, states, (c, 0.0))
    assert got == []  # stopped 18 m before the line: still under the sign's influence
    mon = RedLightMonitor([RouteStopLine(100.0, "sign", None)], (), BUS_HALF_LENGTH)
    got = [i for k, c in enumerate([70.0, 80.0, 90.0, 97.0, 99.5, 101.0])
           for i in mon.update(0.1 * k, c, 0.0, 0.0, 5.0, states, (c, 0.0))]
    assert [(i.type, i.time_s) for i in got] == [(T.STOP_SIGN, pytest.approx(0.5))]


# -- the set of routes: compute_global_statistics ---------------------------------------------------------
def test_infractions_per_km_sum_over_routes_of_count_over_route_km():
    a = RouteResult.build(50.0, {T.COLLISION_VEHICLE: 1}, route_length_m=2000.0, duration_s=1.0, status="blocked")
    b = RouteResult.build(100.0, {T.COLLISION_VEHICLE: 1, T.RED_LIGHT: 2}, route_length_m=500.0, duration_s=1.0,
                          status="completed")
    never_moved = RouteResult.build(0.0, {T.COLLISION_STATIC: 3}, route_length_m=800.0, duration_s=1.0,
                                    status="blocked")
    s = summarize([a, b, never_moved])
    per = s["infractions_per_km_by_type"]
    assert per["collision_vehicle"] == pytest.approx(1 / 1.0 + 1 / 0.5)  # not 2 / 1.5
    assert per["red_light"] == pytest.approx(2 / 0.5)
    assert per["collision_static"] == 0.0  # RC 0: left out
    assert s["infractions"]["collision_static"] == 3


def test_spread_is_the_sample_standard_deviation_nan_for_one_route():
    rs = [RouteResult.build(rc, {}, route_length_m=100.0, duration_s=1.0, status="completed") for rc in (20, 40, 90)]
    s = summarize(rs)
    assert s["driving_score_std"] == pytest.approx(math.sqrt(((20 - 50) ** 2 + (40 - 50) ** 2 + 40 ** 2) / 2))
    assert math.isnan(summarize(rs[:1])["driving_score_std"])
