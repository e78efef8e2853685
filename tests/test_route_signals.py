"""Signal plans set by scenarios, the left turn's green on the route, stream spacing, the baseline's lane changes."""

from __future__ import annotations

import numpy as np
import pytest

import tasks
from tasks.scenarios.left_turn import free_drive_time
from unicve_sim.road.signals import GREEN, SignalPlan, Stage


def _reset(name: str, seed: int):
    env = tasks.load(name, seed=seed)
    env.reset()
    return env


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_route_left_turn_green_is_on_when_the_bus_arrives(seed):
    env = _reset("bus_route", seed)
    task = env.task
    lt = task.scenarios[0]
    green_start = lt.events["green_start_s"]
    _, _, _, wait = lt.geometry(task)
    front0 = task.config.start_s + task.bus.spec.wheelbase + task.bus.spec.front_overhang
    t_arrive = free_drive_time(wait - front0, task.config.initial_speed)
    assert 7.0 <= t_arrive - green_start <= 12.0
    group = task.next_signal_group(lt.s_start)
    plan = task.signal_plan(group)
    for t in np.linspace(green_start + 0.05, t_arrive + 8.0, 20):
        assert plan.states(t)[plan.groups.index(group)] == GREEN, t


def test_free_drive_time():
    assert free_drive_time(0.0, 5.0) == 0.0
    assert free_drive_time(110.0, 11.0) == pytest.approx(10.0)
    # 0 -> 11 m/s at 1 m/s^2 covers 60.5 m in 11 s, then cruise
    assert free_drive_time(60.5 + 22.0, 0.0) == pytest.approx(13.0)
    with pytest.raises(ValueError, match="distance"):
        free_drive_time(-1.0, 2.0)


def test_set_signal_plan_replaces_whole_plans_and_names_bad_groups():
    env = _reset("crosswalk_yield", 0)
    task = env.task
    j1 = task.signal_plan("j1_ns")
    shifted = SignalPlan(j1.groups, j1.stages, j1.offset_s + 5.0)
    task.set_signal_plan(shifted)
    assert task.signal_plan("j1_ew") is shifted
    with pytest.raises(ValueError, match="unknown groups"):
        task.set_signal_plan(SignalPlan(("nowhere",), (Stage(("nowhere",), 10.0),)))
    with pytest.raises(ValueError, match="split"):
        task.set_signal_plan(SignalPlan(("j1_ns",), (Stage(("j1_ns",), 10.0),)))


@pytest.mark.parametrize("seed", range(6))
def test_left_turn_stream_cars_of_one_lane_never_spawn_inside_each_other(seed):
    env = _reset("unprotected_left_turn", seed)
    task = env.task
    lt = task.scenarios[0]
    from agents.drivers import make_driver

    drv = make_driver("expert")
    ts = env.reset()
    drv.reset(env)
    ts = env.step(drv.act(ts))  # the bus starts at s_start: the stream is scheduled
    assert lt.started
    for lane in set(lt.approach):
        ks = [k for k in range(lt.n_used) if lt.approach[k] == lane]
        for a in ks:
            for b in ks:
                if a == b:
                    continue
                # positions of both at the later spawn time, at their cruise speeds
                t = max(lt.spawn_time[a], lt.spawn_time[b])
                sa = lt.spawn_s[a] + lt.speed[a] * (t - lt.spawn_time[a])
                sb = lt.spawn_s[b] + lt.speed[b] * (t - lt.spawn_time[b])
                need = 0.5 * (task.fleet.length[lt.cars[a]] + task.fleet.length[lt.cars[b]])
                assert abs(sa - sb) >= need, (lane, a, b, sa, sb)


def test_no_interaction_lane_changes_do_not_look_back():
    from agents.drivers import make_driver
    from agents.drivers.expert import LaneChangePlanner

    assert make_driver("no_interaction").planner.check_followers is False
    assert make_driver("expert").planner.check_followers is True
    with pytest.raises(ValueError, match="check_followers"):
        LaneChangePlanner(check_followers="no")
