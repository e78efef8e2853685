"""The expert driver: its decision rules, and its score on the basic tasks through the CLI.

Default size: 2 episodes per task. ``--full``: 20 episodes per task (the issue's bar: mean DS >= 95 and no
collision), the same as ``unicve-sim run TASK --driver expert --episodes 20 --seed 0``.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from agents.drivers import make_driver
from agents.drivers.expert import (
    ExpertConfig,
    ExpertDriver,
    LaneChangePlanner,
    Limit,
    Situation,
    StopLine,
    travel_time,
)
from unicve_sim.cli import main
from unicve_sim.road.signals import AMBER, GREEN, RED

COLLISIONS = ("collision_pedestrian", "collision_vehicle", "collision_static")


def test_registered_as_expert():
    assert isinstance(make_driver("expert"), ExpertDriver)
    with pytest.raises(ValueError, match="driving task"):
        make_driver("expert").reset(object())


def test_travel_time_accelerates_then_cruises():
    assert travel_time(50.0, 10.0, 1.0, 10.0) == pytest.approx(5.0)
    assert travel_time(8.0, 0.0, 1.0, 10.0) == pytest.approx(4.0)  # 0.5 a t^2
    assert travel_time(100.0, 0.0, 1.0, 10.0) == pytest.approx(10.0 + 50.0 / 10.0)


def _situation(v: float) -> Situation:
    z = np.zeros(0)
    return Situation(task=None, world=None, route=None, s=0.0, d=0.0, front=0.0, rear=0.0, v=v, v_cruise=11.6,
                     lane_width=3.5, actor_s=z, actor_d=z, actor_v=z, actor_len=z, actor_wid=z, actor_head=z)


def test_the_most_restrictive_limit_wins():
    drv = ExpertDriver()
    sit = _situation(10.0)
    free = drv.acceleration(sit, [])
    assert 0 < free <= ExpertConfig().max_accel
    stop_far = drv.acceleration(sit, [Limit("x", gap=80.0)])
    stop_near = drv.acceleration(sit, [Limit("x", gap=20.0)])
    assert stop_near < stop_far < free
    both = drv.acceleration(sit, [Limit("x", gap=80.0), Limit("y", gap=20.0), Limit("z", speed=11.0)])
    assert both == pytest.approx(stop_near)
    assert drv.acceleration(sit, [Limit("cap", speed=6.0)]) == pytest.approx(-1.5 * 4.0)  # brake onto a cap


class _SignalTask:
    """Just what the stop-line rule reads."""

    def __init__(self, dist, state, t_left):
        self.dist, self.state, self.t_left = dist, state, t_left

    def next_signal(self, w):
        return self.dist, self.state, "g"

    def signal_time_to_change(self, group, t):
        return self.t_left


class _W:
    time = 0.0


def _decide(rule, dist, state, v, t_left=2.0):
    sit = _situation(v)
    sit.task, sit.world = _SignalTask(dist, state, t_left), _W()
    return [lim.name for lim in rule.limits(sit, ExpertConfig())]


def test_amber_and_the_dilemma_zone():
    assert _decide(StopLine(), 40.0, AMBER, 10.0) == ["stop_line"]  # 1.3 m/s^2 suffices: stop
    assert _decide(StopLine(), 8.0, AMBER, 12.0) == []  # cannot stop, clears before red: go
    assert _decide(StopLine(), 20.0, AMBER, 12.0, t_left=1.0) == ["stop_line"]  # 3.9 m/s^2, would not clear
    rule = StopLine()
    assert _decide(rule, 10.0, AMBER, 12.0) == []  # committed on amber ...
    assert _decide(rule, 9.5, RED, 12.0) == []  # ... and stays committed when it turns red (same line)
    assert _decide(StopLine(), 30.0, RED, 8.0) == ["stop_line"]
    assert _decide(StopLine(), 30.0, GREEN, 8.0) == []
    assert math.isfinite(ExpertConfig().amber_max_decel)


class _LaneTask:
    """Just what the lane-change planner reads: one straight lane with a left neighbour, no stop line."""

    overtaking_allowed = True

    class _Lane:
        id, kind, left, right, length, width = "road/f0", "lane", "road/f1", None, 1000.0, 3.5

    class _Route:
        def __init__(self):
            self.network = self

        def lane(self, lane_id):
            return _LaneTask._Lane

        def lane_at(self, s):
            return _LaneTask._Lane.id

        def lane_offset(self, lane_id):
            return 0.0

    route = _Route()

    def next_stop_line(self, w):
        return math.inf, None


def _behind_slow_car(stop_ahead: float) -> Situation:
    """The bus at 10 m/s, 30 m behind a car at 3 m/s in its lane; ``stop_ahead`` m to a scenario's stop."""
    one = np.ones(1)
    sit = Situation(task=_LaneTask(), world=_W(), route=_LaneTask.route, s=0.0, d=0.0, front=5.4, rear=-1.6, v=10.0,
                    v_cruise=11.6, lane_width=3.5, actor_s=one * 37.6, actor_d=one * 0.0, actor_v=one * 3.0,
                    actor_len=one * 4.5, actor_wid=one * 1.8, actor_head=one * 0.0)
    sit.stop_ahead = stop_ahead
    return sit


def test_no_overtaking_toward_a_scenario_stop():
    """A slow leader is overtaken after ``slow_leader_s``, but not with a scenario's stop (a pickup halt in a bay
    on the lane's side) within ``lc_clear_ahead_m`` + 40 m; in the other lane, that stop brings the bus back."""
    cfg = ExpertConfig()
    for stop_ahead, overtakes in ((math.inf, True), (cfg.lc_clear_ahead_m + 45.0, True),
                                  (cfg.lc_clear_ahead_m + 35.0, False), (57.0, False)):
        planner = LaneChangePlanner()
        for _ in range(int(cfg.slow_leader_s / 0.1) + 2):
            planner.update(_behind_slow_car(stop_ahead), cfg)
        assert (planner.d_to == 3.5) is overtakes, stop_ahead
    planner = LaneChangePlanner()
    planner.d_to = 3.5  # overtaking, the change complete
    sit = _behind_slow_car(math.inf)
    sit.d, sit.actor_s, sit.actor_v = 3.5, np.array([65.4]), np.array([8.0])  # 60 m ahead in the route's lane
    planner.update(sit, cfg)
    assert planner.d_to == 3.5  # the car there is still slow and near: stays out
    sit.stop_ahead = 57.0
    planner.update(sit, cfg)
    assert planner.d_to == 0.0  # the stop comes: back into the route's lane


@pytest.mark.parametrize("task", ["car_following", "lane_change", "right_turn"])
def test_expert_scores_on_the_basic_tasks(task, full, tmp_path):
    episodes = 20 if full else 2
    out = tmp_path / f"{task}.json"
    assert main(["run", task, "--driver", "expert", "--seed", "0", "--episodes", str(episodes),
                 "--json", str(out), "--no-progress"]) == 0
    data = json.loads(out.read_text())
    results = [ep["result"] for ep in data["episodes"]]
    assert len(results) == episodes
    for r in results:
        for key in ("route_completion", "infraction_penalty", "driving_score", "infractions", "route_length_m",
                    "duration_s"):
            assert key in r
        assert sum(r["infractions"].get(k, 0) for k in COLLISIONS) == 0, r["infractions"]
        assert r["infractions"].get("red_light", 0) == 0
    assert data["summary"]["driving_score"] >= 95.0
    assert np.mean([r["driving_score"] for r in results]) == pytest.approx(data["summary"]["driving_score"])
    profiles = [ep["profiles"]["columns"] for ep in data["episodes"]]
    if task == "car_following":
        assert all(np.isfinite(np.array(p["thw_leader_s"], float)).mean() > 0.5 for p in profiles)
    if task == "lane_change":  # overtakes the truck: the truck ends up behind, in the other lane
        assert any(np.isfinite(np.array(p["thw_follower_s"], float)).any() for p in profiles)
        assert any(np.max(p["route_d"]) > 2.5 for p in profiles)
        assert any(np.max(p["lane_change_active"]) == 1.0 for p in profiles)
    if task == "right_turn":  # crossing traffic has a finite time to the conflict point at times
        assert any(np.isfinite(np.array(p["tti_min_s"], float)).any() for p in profiles)


def test_the_request_expert_pulls_in_only_after_the_hail():
    """``expert_on_request`` (a DAgger teacher) knows of a pickup when the hailer has waved; the expert
    knows it from the script at once. Both pick the passenger up."""
    import tasks
    from agents.drivers.expert import RequestExpertDriver
    from agents.rl.reward import infraction_counts

    assert isinstance(make_driver("expert_on_request"), RequestExpertDriver)
    assert make_driver("expert_on_request").config.pickup_on_request
    assert not make_driver("expert").config.pickup_on_request
    first, picked = {}, {}
    for name in ("expert", "expert_on_request"):
        env = tasks.load("bus_stop_pickup", seed=4, hailers=1, other_bus=False)
        ts = env.reset()
        drv = make_driver(name)
        drv.reset(env)
        while not ts.last():
            ts = env.step(drv.act(ts))
            if name not in first and any(lim.name == "pickup" for lim in drv.last_limits):
                gt = env.task.ground_truth(env.task.world)
                people = next(iter(gt.values()))["people"]
                first[name] = (env.task.world.time, any(p["requesting"] for p in people))
        counts = {t.value: n for t, n in infraction_counts(env.task).items() if n}
        picked[name] = (env.task.monitor.status.value, counts)
    assert first["expert"][0] < first["expert_on_request"][0]
    assert first["expert_on_request"][1]  # the hail had been made when it planned the halt
    assert picked == {"expert": ("completed", {}), "expert_on_request": ("completed", {})}


def test_a_halt_short_of_the_bay_is_no_deadlock():
    """A late request (``expert_on_request``, seed 511: two hailers wave when the bus is 20 m from the bay)
    brings the bus to rest 1.8 m off the bay's centre line. Hailers walk to the door only of a bus where
    a pickup can count, so they stay on the platform; the expert creeps on to steer in and, out of room,
    gives the pickups up and leaves. Before, the hailers stood at its door and it waited for good."""
    import tasks
    from agents.rl.reward import infraction_counts

    env = tasks.load("bus_stop_pickup", seed=511)
    ts = env.reset()
    drv = make_driver("expert_on_request")
    drv.reset(env)
    scenario = env.task.scenarios[0]
    while not ts.last():
        ts = env.step(drv.act(ts))
        w = env.task.world
        if abs(w.route_d - scenario.geo.bay_offset) > scenario.monitor.config.lateral_tolerance_m:
            states = {sc.state for sc, role in zip(scenario.scripts, scenario.role) if role == "hailer"}
            assert not states & {"boarding", "at_door"}, (w.time, states)
    counts = {t.value: n for t, n in infraction_counts(env.task).items() if n}
    assert env.task.monitor.status.value == "completed" and counts == {"missed_pickup": 2}
