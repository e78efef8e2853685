"""Road geometry, topology and the town map."""

from __future__ import annotations

import numpy as np
import pytest

from unicve_sim.road import (BUS_ROUTE_LANES, GeometryError, Lane, Path, RoadNetwork, Route, Segment,
                             SignalPlan, Stage, build_town, bus_route, fillet, signal_plans)
from unicve_sim.road.signals import AMBER, GREEN, RED


def test_line_projection_is_exact():
    p = Path.line((0, 0), (10, 0))
    f = p.project(np.array([[3.0, 2.0], [7.5, -1.25]]))
    np.testing.assert_allclose(f.s, [3.0, 7.5])
    np.testing.assert_allclose(f.d, [2.0, -1.25])
    np.testing.assert_allclose(p.to_world(f.s, f.d), [[3, 2], [7.5, -1.25]])


def test_arc_projection_matches_analytic_values():
    r = 20.0
    # Quarter circle turning left from (r, 0) heading north, centre at the origin.
    arc = Path([Segment(r, 0.0, np.pi / 2, np.pi * r / 2, 1.0 / r)])
    ang = np.radians([10.0, 45.0, 80.0])
    rho = np.array([18.0, 20.0, 23.0])
    pts = np.stack([rho * np.cos(ang), rho * np.sin(ang)], axis=1)
    f = arc.project(pts)
    np.testing.assert_allclose(f.s, ang * r, atol=1e-9)
    np.testing.assert_allclose(f.d, r - rho, atol=1e-9)  # left of travel = toward the centre
    np.testing.assert_allclose(f.heading, ang + np.pi / 2, atol=1e-9)
    np.testing.assert_allclose(arc.to_world(f.s, f.d), pts, atol=1e-9)
    np.testing.assert_allclose(arc.end_pose, (0.0, r, np.pi), atol=1e-9)


def test_right_turning_arc_and_offsets():
    r = 10.0
    arc = Path([Segment(0.0, 0.0, 0.0, np.pi * r / 2, -1.0 / r)])  # turns right, centre (0, -r)
    np.testing.assert_allclose(arc.end_pose, (r, -r, -np.pi / 2), atol=1e-9)
    inner = arc.offset(-2.0)  # right of travel = inside of a right turn
    assert inner.length == pytest.approx(np.pi * (r - 2) / 2)
    # A point 1 m outside the circle at 45 degrees: left of a right turn, so d = +1, s = r * pi / 4.
    c = np.array([0.0, -r])
    f = arc.project(c + (r + 1.0) * np.array([np.cos(np.pi / 4), np.sin(np.pi / 4)]))
    assert f.d == pytest.approx(1.0)
    assert f.s == pytest.approx(r * np.pi / 4)


def test_fillet_joins_poses_with_continuous_heading():
    p = fillet((1.75, -15, np.pi / 2), (-15, 5.25, np.pi))
    np.testing.assert_allclose(p.end_pose, (-15, 5.25, np.pi), atol=1e-9)
    poses = p.sample(0.25)
    assert np.all(np.abs(np.diff(np.unwrap(poses[:, 2]))) < 0.05)
    with pytest.raises(GeometryError, match="not ahead"):
        fillet((0, 0, 0), (-10, 10, np.pi / 2))


def test_bad_geometry_names_the_lane():
    with pytest.raises(GeometryError, match="zero-length"):
        Path.line((1, 1), (1, 1), "lane_zero")
    a = Lane("a", Path.line((0, 0), (10, 0)), 3.5, 10, "r")
    b = Lane("b", Path.line((12, 0), (20, 0)), 3.5, 10, "r", predecessors=("a",))
    net = RoadNetwork(lanes={"a": Lane("a", a.path, 3.5, 10, "r", successors=("b",)), "b": b})
    with pytest.raises(GeometryError, match="lane a ends 2.00 m from the start of its successor b"):
        net.validate()
    ok = RoadNetwork(lanes={"a": a, "b": b})
    with pytest.raises(GeometryError, match="lane b is not a successor of a"):
        Route(ok, ["a", "b"])
    with pytest.raises(KeyError, match="unknown lane 'nope'"):
        Route(ok, ["nope"])


def test_town_has_the_required_places():
    net = build_town(0)
    assert net.junctions["j1"].signalised
    assert net.roads["west"].lanes_forward == 2 and net.roads["blvd"].lanes_backward == 2
    assert net.roads["narrow"].lanes_forward == 1 and net.lane("narrow/f0").opposing == "narrow/b0"
    assert "stop_west" in net.bus_stops
    assert net.crosswalks["cw_blvd"].signal_group == "blvd_cw"
    assert net.lane("west/f0").left == "west/f1" and net.lane("west/f1").opposing == "west/b1"
    assert len(net.buildings) > 60
    # Buildings never sit on a lane.
    for lane in net.lanes.values():
        pts = lane.path.sample(5.0)[:, :2]
        for b in net.buildings:
            assert np.min(np.hypot(pts[:, 0] - b.centre[0], pts[:, 1] - b.centre[1])) > 4.0


def test_town_is_deterministic_per_seed():
    a, b, c = build_town(3), build_town(3), build_town(4)
    assert [x.centre for x in a.buildings] == [x.centre for x in b.buildings]
    assert [x.centre for x in a.buildings] != [x.centre for x in c.buildings]


def test_bus_route_is_connected_and_long_enough():
    net = build_town(0)
    r = bus_route(net)
    assert r.lane_ids == BUS_ROUTE_LANES
    assert 1500 <= r.length <= 3000
    poses = r.path.sample(1.0)
    steps = np.hypot(np.diff(poses[:, 0]), np.diff(poses[:, 1]))
    assert steps.max() < 1.01
    # Projection of points on the route returns their own s.
    s = np.array([10.0, 300.0, 900.0, 1500.0])
    f = r.project(r.path.to_world(s, np.zeros(4)))
    np.testing.assert_allclose(f.s, s, atol=1e-6)


def test_signal_plan_cycle():
    plan = SignalPlan(("a", "b"), (Stage(("a",), 10.0, 3.0, 2.0), Stage(("b",), 10.0, 3.0, 2.0)))
    assert plan.cycle_s == 30.0
    assert list(plan.states(0.0)) == [GREEN, RED]
    assert list(plan.states(11.0)) == [AMBER, RED]
    assert list(plan.states(14.0)) == [RED, RED]
    assert list(plan.states(16.0)) == [RED, GREEN]
    assert plan.time_to_change(8.0, "a") == pytest.approx(2.0, abs=0.11)
    with pytest.raises(ValueError, match="unknown signal group 'c'"):
        SignalPlan(("a",), (Stage(("c",), 5.0),))
    assert len(signal_plans()) == 2
