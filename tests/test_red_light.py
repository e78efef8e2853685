"""Red-light and stop-sign infractions: the unit rules, and the monitor wired into a real task."""

from __future__ import annotations

import numpy as np
import pytest

import tasks
from agents.drivers.expert import ExpertDriver
from agents.drivers.pure_pursuit import PurePursuitDriver
from unicve_sim.metrics import InfractionType, infraction_penalty
from unicve_sim.metrics.red_light import RedLightMonitor, RouteStopLine
from unicve_sim.road.signals import AMBER, GREEN, RED
from unicve_sim.runner import run_episode

GROUPS = ("a", "b")
HALF = 3.5  # the bus's half length: the tail segment runs from 2.8 m to 4.5 m behind its centre


def _monitor(**kw) -> RedLightMonitor:
    lines = [RouteStopLine(50.0, "sl_a", "a"), RouteStopLine(120.0, "sign", None)]
    return RedLightMonitor(lines, GROUPS, HALF, **kw)


def _drive(mon, centres, states, speeds=None, d=0.0):
    out = []
    for k, (c, st) in enumerate(zip(centres, states)):
        v = 5.0 if speeds is None else speeds[k]
        out += mon.update(0.1 * k, c, d, 0.0, v, np.array(st), (c, 0.0))
    return out


def test_the_rear_crossing_on_red_is_one_infraction():
    # RunningRedLightTest: the tail segment [centre - 4.5, centre - 2.8] meets the line at centre 52.8..54.5
    mon = _monitor()
    got = _drive(mon, [40, 45, 49.9, 50.4, 52.0, 53.0, 54.0, 60, 70], [(RED, GREEN)] * 9)
    assert [i.type for i in got] == [InfractionType.RED_LIGHT]
    assert got[0].time_s == pytest.approx(0.5)  # the first sample with the tail on the line
    assert got[0].details["stop_line"] == "sl_a" and got[0].details["signal_group"] == "a"
    assert mon.infractions == tuple(got)


def test_a_tail_passing_the_line_between_two_samples_is_seen():
    assert len(_drive(_monitor(), [50.0, 52.5, 54.7, 57.0], [(RED, GREEN)] * 4)) == 1


@pytest.mark.parametrize("state", [GREEN, AMBER])
def test_crossing_on_green_or_amber_is_fine(state):
    assert _drive(_monitor(), [45, 49, 51, 53, 54, 55, 58], [(state, RED)] * 7) == []


def test_other_groups_and_other_lanes_do_not_count():
    assert _drive(_monitor(), [45, 53, 55], [(GREEN, RED)] * 3) == []  # group b is red, the line is group a's
    assert _drive(_monitor(), [45, 53, 55], [(RED, RED)] * 3, d=3.5) == []  # the tail in the next lane


def test_stop_sign_needs_a_stop_while_it_affects_the_bus():
    # RunningStopTest: affected from 25 m before the line (5 m box + 20 m of lane ahead) to the line
    rolling = _monitor()
    got = _drive(rolling, [90, 100, 110, 116, 119, 121], [(GREEN, GREEN)] * 6)
    assert [i.type for i in got] == [InfractionType.STOP_SIGN]
    assert got[0].time_s == pytest.approx(0.5)  # judged on leaving its influence
    stopped = _monitor()  # a stop anywhere in the 25 m clears it, here 20 m before the line
    speeds = [5.0, 5.0, 0.05, 3.0, 3.0, 3.0, 3.0]
    assert _drive(stopped, [90, 96, 100, 105, 116, 119, 121], [(GREEN, GREEN)] * 7, speeds) == []
    early = _monitor()  # a stop before the sign affects the bus does not count
    assert len(_drive(early, [90, 90, 100, 116, 121], [(GREEN, GREEN)] * 5, [0.0, 0.0, 5.0, 5.0, 5.0])) == 1


def test_bad_inputs_name_the_value():
    with pytest.raises(ValueError, match="centre_s"):
        _monitor().update(0.0, float("nan"), 0.0, 0.0, 1.0, np.array([RED, RED]), (0, 0))
    with pytest.raises(ValueError, match="signal_states"):
        _monitor().update(0.0, 1.0, 0.0, 0.0, 1.0, np.array([RED]), (0, 0))
    with pytest.raises(ValueError, match="'zz'"):
        RedLightMonitor([RouteStopLine(1.0, "x", "zz")], GROUPS)
    with pytest.raises(ValueError, match="half_length_m"):
        RedLightMonitor([], GROUPS, 0.0)
    with pytest.raises(ValueError, match="lane_width"):
        RedLightMonitor([RouteStopLine(1.0, "x", "a", lane_width=-1.0)], GROUPS)


class _IgnoresSignals(PurePursuitDriver):
    """Tracks the route at a fixed throttle and never looks at the signals."""

    def act(self, timestep):
        obs = timestep.observation
        route = np.asarray(obs["route_ahead"], dtype=float).reshape(-1, 2)
        speed = float(obs["ego_state"][0])
        return np.array([0.45 if speed < 9.0 else 0.0, 0.0, self.steer(route, max(speed, 0.0))])


def _to_the_junction(driver, steps=420):
    # offset 10 s: J1 north-south is red from t = 18 s to 50 s, when the bus reaches its stop line
    env = tasks.load("free_drive", seed=0, signal_offset_range_s=(10.0, 10.0))
    return env, run_episode(env, driver, max_steps=steps).record


def test_running_the_red_at_j1_costs_0_7():
    env, rec = _to_the_junction(_IgnoresSignals())
    assert env.task.world.route_s > 300.0  # through the junction
    r = rec.result
    assert r.infractions[InfractionType.RED_LIGHT] == 1
    assert next(i for i in rec.infractions if i.type is InfractionType.RED_LIGHT).details["stop_line"] == \
        "stop:south/f1"
    assert r.infraction_penalty == pytest.approx(infraction_penalty({"red_light": 1}))
    assert r.infraction_penalty == pytest.approx(0.7)


def test_the_expert_waits_for_green():
    env, rec = _to_the_junction(ExpertDriver(), steps=380)
    w = env.task.world
    assert rec.result.infractions[InfractionType.RED_LIGHT] == 0
    dist, state = env.task.next_stop_line(w)
    assert state == RED and 0.0 < dist < 4.0 and abs(w.ego_speed) < 0.1  # waiting at the line
