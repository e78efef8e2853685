"""CARLA LB1.0 scoring, route-ending rules, collision counting, interaction profiles, episode records."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from unicve_sim.constants import Semantic
from unicve_sim.metrics import (
    EXTENSION_PENALTY,
    LB1_PENALTY,
    CollisionTracker,
    EndingRules,
    EpisodeRecord,
    Infraction,
    InfractionType,
    ProfileRecorder,
    RouteMonitor,
    RouteMonitorConfig,
    RouteResult,
    RouteStatus,
    driving_score,
    extended_penalty,
    infraction_penalty,
    load_results,
    summarize,
    time_headway,
    time_to_intersection,
)
from unicve_sim.metrics.route_lanes import LaneBand, RouteLanes

T = InfractionType


# ---------------------------------------------------------------------------------------------- scoring
def test_paper_example_ds_31_5():
    r = RouteResult.build(
        90.0,
        {T.COLLISION_PEDESTRIAN: 1, T.RED_LIGHT: 1},
        route_length_m=1000.0,
        duration_s=100.0,
        status="timeout",
    )
    assert r.infraction_penalty == pytest.approx(0.35)
    assert r.driving_score == pytest.approx(31.5)
    assert driving_score(
        90, infraction_penalty({"collision_pedestrian": 1, "red_light": 1})
    ) == pytest.approx(31.5)


@pytest.mark.parametrize(
    ("kind", "coef"),
    [
        (T.COLLISION_PEDESTRIAN, 0.50),
        (T.COLLISION_VEHICLE, 0.60),
        (T.COLLISION_STATIC, 0.65),
        (T.RED_LIGHT, 0.70),
        (T.STOP_SIGN, 0.80),
    ],
)
def test_each_lb1_coefficient(kind, coef):
    assert LB1_PENALTY[kind] == coef
    assert infraction_penalty({kind: 1}) == pytest.approx(coef)
    assert infraction_penalty({kind: 3}) == pytest.approx(coef**3)
    assert kind.is_lb1 and kind.coefficient == coef


@pytest.mark.parametrize(
    ("kind", "coef"),
    [
        (T.YIELD_FAILURE, 0.70),
        (T.MISSED_PICKUP, 0.80),
        (T.UNNEEDED_STOP, 0.90),
        (T.HARD_BRAKING_IMPOSED, 0.95),
    ],
)
def test_extension_coefficients_only_in_extended_penalty(kind, coef):
    assert EXTENSION_PENALTY[kind] == coef
    assert infraction_penalty({kind: 2}) == 1.0
    assert extended_penalty({kind: 2}) == pytest.approx(coef**2)
    assert extended_penalty({kind: 1, T.RED_LIGHT: 1}) == pytest.approx(coef * 0.7)
    assert extended_penalty({kind: 1}, coefficients={kind: 0.5}) == pytest.approx(0.5)


def test_events_carry_no_coefficient():
    counts = {T.OFF_ROUTE: 4, T.ROUTE_TIMEOUT: 1, T.VEHICLE_BLOCKED: 1, T.ROUTE_DEVIATION: 1}
    assert infraction_penalty(counts) == 1.0
    assert extended_penalty(counts) == 1.0
    assert all(t.is_event and t.coefficient is None for t in counts)
    with pytest.raises(ValueError, match="off_route"):
        extended_penalty({}, coefficients={T.OFF_ROUTE: 0.5})


def test_off_route_factor():
    assert infraction_penalty({}, 0.2) == pytest.approx(0.8)
    assert infraction_penalty({T.COLLISION_VEHICLE: 1}, 0.25) == pytest.approx(0.6 * 0.75)
    assert extended_penalty({T.YIELD_FAILURE: 1}, 0.5) == pytest.approx(0.35)
    r = RouteResult.build(
        80, {}, route_length_m=500, duration_s=60, status="completed", off_route_fraction=0.1
    )
    assert r.driving_score == pytest.approx(72.0)


def test_set_ds_is_mean_of_route_ds_not_product_of_means():
    a = RouteResult.build(
        100, {T.COLLISION_PEDESTRIAN: 1}, route_length_m=1000, duration_s=90, status="completed"
    )
    b = RouteResult.build(20, {}, route_length_m=1000, duration_s=300, status="blocked")
    s = summarize([a, b])
    assert s["driving_score"] == pytest.approx(35.0)  # (50 + 20) / 2
    assert s["route_completion"] * s["infraction_penalty"] == pytest.approx(45.0)  # 60 x 0.75
    assert s["driving_score"] != pytest.approx(s["route_completion"] * s["infraction_penalty"])
    assert s["driving_score_std"] == pytest.approx(15.0 * math.sqrt(2.0))  # sample std, N - 1
    assert s["statuses"] == {"completed": 1, "blocked": 1}


def test_infractions_per_km():
    r = RouteResult.build(
        50,
        {T.COLLISION_VEHICLE: 2, T.RED_LIGHT: 1, T.OFF_ROUTE: 5},
        route_length_m=2000,
        duration_s=200,
        status="timeout",
    )
    assert r.km_driven == pytest.approx(1.0)
    assert r.infractions_per_km == pytest.approx(3.0)  # events (off_route) are not counted
    assert r.infractions_per_km_by_type()["collision_vehicle"] == pytest.approx(2.0)
    r2 = RouteResult.build(100, {T.STOP_SIGN: 1}, route_length_m=1000, duration_s=100, status="completed")
    s = summarize([r, r2])
    assert s["km_driven"] == pytest.approx(2.0)
    assert s["infractions_per_km"] == pytest.approx(3.0 / 1.0 + 1.0 / 1.0)  # summed over routes
    assert s["infractions"]["collision_vehicle"] == 2


def test_result_to_dict_keys_and_round_trip():
    r = RouteResult.build(
        75.5, {T.COLLISION_STATIC: 1}, route_length_m=321.0, duration_s=44.0, status="deviated", name="r1"
    )
    d = r.to_dict()
    for key in (
        "route_completion",
        "infraction_penalty",
        "driving_score",
        "infractions",
        "route_length_m",
        "duration_s",
    ):
        assert key in d
    assert d["infractions"]["collision_static"] == 1 and d["infractions"]["red_light"] == 0
    assert RouteResult.from_dict(json.loads(json.dumps(d))) == r


def test_scoring_bad_inputs():
    with pytest.raises(ValueError, match="collision_vehicle"):
        infraction_penalty({T.COLLISION_VEHICLE: -1})
    with pytest.raises(ValueError, match="bogus"):
        infraction_penalty({"bogus": 1})
    with pytest.raises(ValueError, match="off_route_fraction"):
        infraction_penalty({}, 1.5)
    with pytest.raises(ValueError, match="off_route_fraction"):
        infraction_penalty({}, float("nan"))
    with pytest.raises(ValueError, match="route_completion"):
        driving_score(101.0, 1.0)
    with pytest.raises(ValueError, match="route_completion"):
        driving_score(float("nan"), 1.0)
    with pytest.raises(ValueError, match="driving_score"):
        RouteResult(
            route_completion=50,
            infraction_penalty=0.5,
            driving_score=30,
            extended_penalty=0.5,
            extended_driving_score=25,
            infractions={},
            route_length_m=10,
            duration_s=1,
            status="completed",
        )
    with pytest.raises(ValueError, match="empty"):
        summarize([])


# ---------------------------------------------------------------------------------------- route monitor
def drive(mon, t0, s0, s1, speed, d=0.0, dt=0.1, y=None):
    """Drive a straight east-west route (s = x, d = y) from s0 to s1 at a constant speed."""
    t, s = t0, s0
    n = max(1, round(abs(s1 - s0) / (speed * dt))) if speed > 0 else 0
    for _ in range(n):
        t += dt
        s += math.copysign(speed * dt, s1 - s0)
        mon.update(t, s, d, speed, (s, d if y is None else y), dt)
        if mon.done:
            break
    return t, s


def test_full_route_completes_with_rc_100():
    mon = RouteMonitor(100.0, (100.0, 0.0))
    mon.update(0.1, 0.0, 0.0, 0.0, (0.0, 0.0), 0.1)
    t, _ = drive(mon, 0.1, 0.0, 100.0, 10.0)
    assert mon.status is RouteStatus.COMPLETED
    assert mon.route_completion == pytest.approx(100.0)
    r = mon.result()
    assert r.status is RouteStatus.COMPLETED and r.driving_score == pytest.approx(100.0)
    assert r.duration_s == pytest.approx(t)
    assert mon.off_route_fraction == 0.0
    with pytest.raises(RuntimeError, match="completed"):
        mon.update(t + 0.1, 100.0, 0.0, 0.0, (100.0, 0.0), 0.1)


def test_completion_needs_99_percent_and_10_m():
    # 2 km route: 99 % leaves 20 m; at 12 m from the end progress is 99.4 % but the route goes on
    mon = RouteMonitor(2000.0, (2000.0, 0.0))
    mon.update(0.1, 0.0, 0.0, 0.0, (0.0, 0.0), 0.1)
    t, s = drive(mon, 0.1, 0.0, 1988.0, 10.0)
    assert s == pytest.approx(1988.0)
    assert mon.max_progress_m / 2000 >= 0.99
    assert not mon.done
    for _ in range(20):  # stand 12 m from the end
        t += 0.1
        mon.update(t, s, 0.0, 0.0, (s, 0.0), 0.1)
    assert not mon.done
    drive(mon, t, s, 1991.0, 1.0)
    assert mon.status is RouteStatus.COMPLETED
    assert mon.route_completion == pytest.approx(100.0)


def test_near_the_end_without_99_percent_progress_is_not_completed():
    # 5 m beside the route and 7 m from its end, 95 % passed: RC 95 (no lateral condition), not completed
    mon = RouteMonitor(100.0, (100.0, 0.0))
    mon.update(0.0, 0.0, 5.0, 0.0, (0.0, 5.0), 0.1)
    drive(mon, 0.0, 0.0, 95.0, 10.0, d=5.0)
    assert not mon.done
    assert mon.route_completion == pytest.approx(95.0)


def test_deviation_over_30_m_ends_route():
    lanes = RouteLanes.uniform(500.0, [LaneBand(0.0, 1.75, "same")])
    mon = RouteMonitor(500.0, (500.0, 0.0), lanes=lanes)
    t, s = drive(mon, 0.0, 0.0, 50.0, 10.0)
    mon.update(t + 0.1, s, 29.9, 5.0, (s, 29.9), 0.1)
    assert not mon.done
    mon.update(t + 0.2, s, -30.0, 5.0, (s, -30.0), 0.1)  # InRouteTest: deviated unless closer than 30 m
    assert mon.status is RouteStatus.DEVIATED
    kinds = [i.type for i in mon.infractions]
    assert T.ROUTE_DEVIATION in kinds and T.OFF_ROUTE in kinds


def test_blocked_after_180_s_below_0_1_mps():
    mon = RouteMonitor(1000.0, (1000.0, 0.0))  # timeout 805 s
    t, s = drive(mon, 0.0, 0.0, 20.0, 5.0)
    t_stop = t + 0.1
    t = t_stop
    while t < t_stop + 179.9 - 1e-9:
        mon.update(t, s, 0.0, 0.05, (s, 0.0), 0.1)
        t = round(t + 0.1, 6)
    assert not mon.done
    # moving again resets the clock
    mon.update(t, s, 0.0, 0.2, (s, 0.0), 0.1)
    t_stop = round(t + 0.1, 6)
    t = t_stop
    while not mon.done:
        mon.update(t, s, 0.0, 0.0, (s, 0.0), 0.1)
        t = round(t + 0.1, 6)
    assert mon.status is RouteStatus.BLOCKED
    assert mon.elapsed_s - (t_stop - 0.0) == pytest.approx(180.0, abs=1e-6)
    assert mon.infractions[-1].type is T.VEHICLE_BLOCKED


def test_timeout_formula():
    rules = EndingRules()
    assert rules.timeout_s(100.0) == pytest.approx(85.0)
    mon = RouteMonitor(100.0, (100.0, 0.0))
    assert mon.timeout_limit_s == pytest.approx(85.0)
    t = 0.0
    s = 0.0
    while not mon.done:
        t = round(t + 0.1, 6)
        s += 0.05  # 0.5 m/s: slow but not blocked
        mon.update(t, s, 0.0, 0.5, (s, 0.0), 0.1)
        if t < 85.0:
            assert not mon.done
    assert mon.status is RouteStatus.TIMEOUT
    assert t == pytest.approx(85.0)
    assert mon.result().route_completion == pytest.approx(42.5, abs=0.2)


def test_ending_rules_are_overridable():
    rules = EndingRules(blocked_time_s=2.0, max_deviation_m=5.0, timeout_s_per_m=0.1, timeout_margin_s=0.0)
    mon = RouteMonitor(50.0, (50.0, 0.0), rules=rules)
    assert mon.timeout_limit_s == pytest.approx(5.0)
    t = 0.0
    while not mon.done:
        t = round(t + 0.1, 6)
        mon.update(t, 0.0, 0.0, 0.0, (0.0, 0.0), 0.1)
    assert mon.status is RouteStatus.BLOCKED and t == pytest.approx(2.2)  # stopped for more than 2 s
    mon = RouteMonitor(50.0, (50.0, 0.0), rules=rules)
    mon.update(0.1, 1.0, 5.5, 3.0, (1.0, 5.5), 0.1)
    assert mon.status is RouteStatus.DEVIATED
    with pytest.raises(ValueError, match="blocked_time_s"):
        EndingRules(blocked_time_s=0.0)
    with pytest.raises(ValueError, match="safe_deviation_m"):
        EndingRules(safe_deviation_m=40.0)
    with pytest.raises(ValueError, match="max_unsafe_fraction"):
        EndingRules(max_unsafe_fraction=0.0)
    with pytest.raises(ValueError, match="progress_slack_m"):
        RouteMonitorConfig(progress_slack_m=float("nan"))


def test_off_route_driving_is_charged_once_through_the_factor():
    # 30 of 90 m advanced in an opposite lane: RC 90 (not reduced), factor 1 - 30/90
    lanes = RouteLanes.uniform(100.0, [LaneBand(0.0, 1.75, "same"), LaneBand(3.5, 1.75, "opposite")])
    mon = RouteMonitor(100.0, (100.0, 0.0), lanes=lanes)
    mon.update(0.1, 0.0, 0.0, 0.0, (0.0, 0.0), 0.1)
    t, s = drive(mon, 0.1, 0.0, 30.0, 10.0)
    t, s = drive(mon, t, s, 60.0, 10.0, d=3.5)
    t, s = drive(mon, t, s, 90.0, 10.0)
    assert not mon.done
    assert mon.route_completion == pytest.approx(90.0)
    assert mon.off_route_distance_m == pytest.approx(30.0)
    assert mon.outside_intervals == [(pytest.approx(30.0), pytest.approx(60.0))]
    assert mon.off_route_fraction == pytest.approx(30.0 / 90.0)
    assert mon.distance_driven_m == pytest.approx(90.0 - 2.0 + 2 * math.hypot(1.0, 3.5))
    offs = [i for i in mon.infractions if i.type is T.OFF_ROUTE]
    assert len(offs) == 1 and offs[0].details["wrong_lane"] and not offs[0].details["outside_lanes"]
    r = mon.result()
    assert r.infraction_penalty == pytest.approx(1.0 - 30.0 / 90.0)
    assert r.driving_score == pytest.approx(90.0 * (1.0 - 30.0 / 90.0))


def test_progress_does_not_jump_and_does_not_double_count():
    mon = RouteMonitor(200.0, (200.0, 0.0))
    mon.update(0.1, 0.0, 0.0, 0.0, (0.0, 0.0), 0.1)
    t, s = drive(mon, 0.1, 0.0, 10.0, 10.0)
    # the projection jumps 40 m ahead in one step (cutting across a loop): at most v*dt + slack counts
    mon.update(t + 0.1, 50.0, 0.0, 10.0, (12.0, 0.0), 0.1)
    assert mon.route_completion == pytest.approx(100 * (10.0 + 1.5) / 200.0)
    # driving backwards and forwards over the same stretch counts it once
    mon2 = RouteMonitor(200.0, (200.0, 0.0))
    mon2.update(0.1, 0.0, 0.0, 0.0, (0.0, 0.0), 0.1)
    t, s = drive(mon2, 0.1, 0.0, 20.0, 5.0)
    t, s = drive(mon2, t, s, 10.0, 5.0)
    t, s = drive(mon2, t, s, 20.0, 5.0)
    assert mon2.route_completion == pytest.approx(10.0)
    assert mon2.distance_driven_m == pytest.approx(40.0)


def test_monitor_bad_inputs_name_the_value():
    mon = RouteMonitor(100.0, (100.0, 0.0))
    with pytest.raises(ValueError, match="speed_mps"):
        mon.update(0.1, 0.0, 0.0, float("nan"), (0.0, 0.0), 0.1)
    with pytest.raises(ValueError, match="lateral_offset_m"):
        mon.update(0.1, 0.0, float("inf"), 0.0, (0.0, 0.0), 0.1)
    with pytest.raises(ValueError, match="dt"):
        mon.update(0.1, 0.0, 0.0, 0.0, (0.0, 0.0), 0.0)
    with pytest.raises(ValueError, match="xy"):
        mon.update(0.1, 0.0, 0.0, 0.0, (0.0, float("nan")), 0.1)
    mon.update(0.1, 0.0, 0.0, 0.0, (0.0, 0.0), 0.1)
    with pytest.raises(ValueError, match="time_s"):
        mon.update(0.1, 0.0, 0.0, 0.0, (0.0, 0.0), 0.1)
    with pytest.raises(ValueError, match="route_length_m"):
        RouteMonitor(0.0, (0.0, 0.0))
    with pytest.raises(ValueError, match="route_end_xy"):
        RouteMonitor(10.0, (0.0,))
    with pytest.raises(ValueError, match="bogus"):
        mon.record_infraction("bogus", 0.1, (0.0, 0.0))


def test_recorded_infractions_enter_the_score():
    mon = RouteMonitor(100.0, (100.0, 0.0))
    mon.update(0.1, 0.0, 0.0, 0.0, (0.0, 0.0), 0.1)
    t, s = drive(mon, 0.1, 0.0, 50.0, 10.0)
    mon.record_infraction(T.RED_LIGHT, t, (s, 0.0), actor_name="signal_3")
    mon.add_infractions([Infraction(T.YIELD_FAILURE, t, (s, 0.0), details={"crosswalk": 2})])
    mon.stop()
    r = mon.result()
    assert r.status is RouteStatus.STOPPED
    assert r.route_completion == pytest.approx(50.0)
    assert r.driving_score == pytest.approx(35.0)
    assert r.extended_driving_score == pytest.approx(50 * 0.7 * 0.7)


# ------------------------------------------------------------------------------------------- collisions
def test_collision_continuous_contact_is_one_event():
    tr = CollisionTracker([Semantic.VEHICLE, Semantic.PEDESTRIAN], ["car", "ped"])
    new = []
    for k in range(21):  # 2 s of contact at 10 Hz
        new += tr.update(k * 0.1, {0}, (1.0, 2.0))
    assert len(new) == 1 and new[0].type is T.COLLISION_VEHICLE
    assert new[0].actor_name == "car" and new[0].position == (1.0, 2.0) and new[0].time_s == 0.0


def test_collision_contact_again_after_5_s_elsewhere_is_two_events():
    tr = CollisionTracker([Semantic.PEDESTRIAN])
    for k in range(10):
        tr.update(round(k * 0.1, 6), {0}, (0.0, 0.0))
    for k in range(10, 60):
        tr.update(round(k * 0.1, 6), set(), (0.2 * (k - 9), 0.0))
    tr.update(6.0, {0}, (10.0, 0.0))  # 6 s after the first hit, 10 m on
    assert [i.type for i in tr.infractions] == [T.COLLISION_PEDESTRIAN] * 2
    assert tr.infractions[1].time_s == pytest.approx(6.0)


def test_collision_types_and_bad_input():
    tr = CollisionTracker([Semantic.SIDEWALK, Semantic.OBSTACLE, Semantic.SIGNAL, Semantic.VEHICLE])
    got = []
    for k, a in enumerate((0, 1, 2, 3)):  # 4 m apart, so the 3 m rule keeps none out
        got += tr.update(float(k), [a], (4.0 * k, 0.0))
    assert [i.type for i in got] == [T.COLLISION_STATIC] * 2 + [T.COLLISION_VEHICLE]  # sidewalk: none
    with pytest.raises(ValueError, match="out of range"):
        tr.update(5.0, {7})
    with pytest.raises(ValueError, match="time_s"):
        tr.update(0.0 - 1.0, set())
    with pytest.raises(ValueError, match="ROAD"):
        CollisionTracker([Semantic.ROAD])
    with pytest.raises(ValueError, match="min_area_m"):
        CollisionTracker([Semantic.VEHICLE], min_area_m=-1.0)
    with pytest.raises(ValueError, match="actor_is_layout"):
        CollisionTracker([Semantic.VEHICLE], actor_is_layout=[True, False])


# --------------------------------------------------------------------------------------------- profiles
def test_time_headway_values():
    assert time_headway(20.0, 10.0) == pytest.approx(2.0)
    assert time_headway(20.0, 0.0) == math.inf
    assert time_headway(-1.0, 5.0) == 0.0
    np.testing.assert_allclose(
        time_headway(np.array([10.0, 30.0, 5.0]), np.array([5.0, 10.0, 0.0])), [2.0, 3.0, np.inf]
    )
    with pytest.raises(ValueError, match="gap_m"):
        time_headway(float("nan"), 1.0)
    with pytest.raises(ValueError, match="speed_mps"):
        time_headway(10.0, -1.0)


def test_time_to_intersection_values():
    assert time_to_intersection((0.0, 0.0), (10.0, 0.0), (50.0, 0.0)) == pytest.approx(5.0)
    assert time_to_intersection((0.0, 0.0), (10.0, 0.0), (50.0, 3.0)) == pytest.approx(5.0)  # abreast
    assert time_to_intersection((0.0, 0.0), (-10.0, 0.0), (50.0, 0.0)) == math.inf  # moving away
    assert time_to_intersection((0.0, 0.0), (0.0, 0.0), (50.0, 0.0)) == math.inf  # standing
    pos = np.array([[0.0, 0.0], [100.0, 10.0], [0.0, -30.0], [5.0, 5.0]])
    vel = np.array([[10.0, 0.0], [-5.0, 0.0], [0.0, -6.0], [1.0, 1.0]])
    tti = time_to_intersection(pos, vel, np.array([50.0, 10.0]))
    # actor 3: r = (45, 5), v = (1, 1): (45 + 5) / 2 = 25 s
    np.testing.assert_allclose(tti, [50 / 10, 50 / 5, np.inf, 25.0])
    per_actor = time_to_intersection(pos[:2], vel[:2], np.array([[20.0, 0.0], [90.0, 10.0]]))
    np.testing.assert_allclose(per_actor, [2.0, 2.0])
    with pytest.raises(ValueError, match="vel"):
        time_to_intersection(pos, np.full((4, 2), np.nan), (0.0, 0.0))
    with pytest.raises(ValueError, match="conflict_point"):
        time_to_intersection(pos, vel, (0.0, 0.0, 0.0))


def _recorder(n=30):
    rec = ProfileRecorder()
    for k in range(n):
        t = 0.1 * (k + 1)
        rec.record(
            t,
            5.0 + 0.1 * k,
            1.0,
            thw_leader_s=time_headway(20.0 - 0.5 * k, 5.0 + 0.1 * k),
            tti_s={"car_1": 10.0 - 0.3 * k, "car_2": math.inf},
            nearest_actor_m=12.5,
            signal_phase=float(k % 3),
        )
    return rec


def test_profile_recorder_columns():
    rec = _recorder()
    arr = rec.as_arrays()
    assert len(rec) == 30
    assert list(arr)[:7] == list(rec.channels[:7])
    assert {"tti/car_1", "tti/car_2", "signal_phase"} <= set(arr)
    np.testing.assert_allclose(arr["tti_min_s"], arr["tti/car_1"])
    assert np.all(np.isinf(arr["thw_follower_s"]))
    with pytest.raises(ValueError, match="signal_phase"):
        rec.record(10.0, 1.0, 0.0, tti_s={"car_1": 1.0, "car_2": 1.0})
    with pytest.raises(ValueError, match="time_s"):
        rec.record(0.05, 1.0, 0.0, tti_s={"car_1": 1.0, "car_2": 1.0}, signal_phase=0.0)
    with pytest.raises(ValueError, match="ego_speed_mps"):
        rec.record(10.0, float("nan"), 0.0)
    with pytest.raises(ValueError, match="car_1"):
        rec.record(10.0, 1.0, 0.0, tti_s={"car_1": float("nan"), "car_2": 1.0}, signal_phase=0.0)


def test_profile_recorder_keeps_every_row_past_its_buffer():
    """The recorder's array doubles when full: rows after each growth keep their values and order, and
    an episode record holds read-only arrays that it writes out as lists."""
    n = 3 * ProfileRecorder.INITIAL_ROWS + 7
    rec = ProfileRecorder()
    for k in range(n):
        rec.record(0.1 * (k + 1), 5.0, 0.0, tti_s={"car_1": float(k)}, signal_phase=float(k % 3))
    arr = rec.as_arrays()
    assert len(rec) == n and len(arr["time_s"]) == n
    np.testing.assert_allclose(arr["time_s"], 0.1 * (np.arange(n) + 1))
    np.testing.assert_allclose(arr["signal_phase"], np.arange(n) % 3)
    snap = rec.snapshot()
    assert not snap["columns"]["time_s"].flags.writeable
    back = ProfileRecorder.from_dict(snap)
    assert back.to_dict() == rec.to_dict()
    assert isinstance(rec.to_dict()["columns"]["time_s"], list)


def test_profile_json_csv_round_trip(tmp_path):
    rec = _recorder()
    rec.to_json(tmp_path / "p.json")
    rec.to_csv(tmp_path / "p.csv")
    for back in (
        ProfileRecorder.from_json(tmp_path / "p.json"),
        ProfileRecorder.from_csv(tmp_path / "p.csv"),
    ):
        assert back.channels == rec.channels
        a, b = rec.as_arrays(), back.as_arrays()
        for c in rec.channels:
            np.testing.assert_array_equal(a[c], b[c])
    assert (tmp_path / "p.csv").read_text().splitlines()[0].startswith("time_s,ego_speed_mps")
    assert not list(tmp_path.glob(".p.*"))  # no temp files left behind


# --------------------------------------------------------------------------------------------- episodes
def test_episode_record_round_trip(tmp_path):
    mon = RouteMonitor(100.0, (100.0, 0.0), name="straight")
    mon.update(0.1, 0.0, 0.0, 0.0, (0.0, 0.0), 0.1)
    t, s = drive(mon, 0.1, 0.0, 100.0, 10.0)
    mon.record_infraction(T.COLLISION_VEHICLE, t, (s, 0.0), actor_id=3, actor_name="car_3")
    ep = EpisodeRecord.from_monitor(mon, _recorder(), meta={"task": "straight", "seed": 3})
    assert ep.result.driving_score == pytest.approx(60.0)
    ep.save_json(tmp_path / "ep.json")
    back = EpisodeRecord.load_json(tmp_path / "ep.json")
    assert back.result == ep.result
    assert back.infractions == ep.infractions
    assert back.meta["seed"] == 3
    np.testing.assert_array_equal(
        back.profile_recorder().as_arrays()["tti/car_1"], _recorder().as_arrays()["tti/car_1"]
    )
    assert summarize(load_results([tmp_path / "ep.json"]))["driving_score"] == pytest.approx(60.0)
    with pytest.raises(ValueError, match="disagrees"):
        EpisodeRecord(result=ep.result, infractions=())
