"""MuJoCo sleeping of actors at rest, the wake bookkeeping, and the pedestrians' physics level of detail."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from unicve_sim.sleep import SleepConfig, TreeSleep

XML = """<mujoco><option timestep="0.005"/>
<worldbody><geom type="plane" size="50 50 .1"/>
<body name="car" pos="0 0 0.5"><joint name="x" type="slide" axis="1 0 0"/>
  <joint name="y" type="slide" axis="0 1 0"/><joint name="yaw" type="hinge" axis="0 0 1"/>
  <geom type="box" size="2 1 0.5" contype="0" conaffinity="0"/></body>
<body name="arm" pos="5 5 1"><joint name="h" type="hinge" axis="0 1 0" stiffness="100" damping="10"/>
  <geom type="capsule" size="0.1 0.5" contype="0" conaffinity="0"/></body>
<body name="ego" pos="-5 -5 0.5"><joint name="ex" type="slide" axis="1 0 0"/>
  <geom type="box" size="1 1 0.5" contype="0" conaffinity="0"/></body>
</worldbody>
<actuator><velocity name="vx" joint="x" kv="1e6"/><velocity name="evx" joint="ex" kv="1e6"/></actuator>
</mujoco>"""


def _model():
    m = mujoco.MjModel.from_xml_string(XML)
    d = mujoco.MjData(m)
    ego = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "ego")
    return m, d, ego


def _tree(m, name):
    return int(m.body_treeid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)])


def test_resting_trees_sleep_but_never_the_ego():
    m, d, ego = _model()
    TreeSleep(m, d, SleepConfig(), (ego,))
    mujoco.mj_step(m, d, 50)
    assert d.tree_asleep[_tree(m, "car")] >= 0 and d.tree_asleep[_tree(m, "arm")] >= 0
    assert d.tree_asleep[_tree(m, "ego")] < 0
    assert d.nv_awake == 1


def test_a_changed_control_wakes_the_tree_and_it_moves():
    m, d, ego = _model()
    sleep = TreeSleep(m, d, SleepConfig(), (ego,))
    mujoco.mj_step(m, d, 50)
    d.ctrl[0] = 3.0
    mujoco.mj_step(m, d, 20)
    assert d.qvel[0] == 0.0, "MuJoCo alone does not wake a tree for a new control (why TreeSleep exists)"
    assert sleep.wake_changed() == 1
    mujoco.mj_step(m, d, 20)
    assert d.qvel[0] == pytest.approx(3.0, abs=0.05)
    assert d.tree_asleep[_tree(m, "car")] < 0


def test_a_moved_spring_anchor_wakes_the_tree():
    m, d, ego = _model()
    sleep = TreeSleep(m, d, SleepConfig(), (ego,))
    mujoco.mj_step(m, d, 50)
    m.qpos_spring[3] = 0.5
    assert sleep.wake_changed() == 1
    mujoco.mj_step(m, d, 400)
    assert d.qpos[3] == pytest.approx(0.5, abs=0.1)  # toward the new anchor (gravity bends it a little)
    assert sleep.wake_changed() == 0  # nothing changed since


def test_sleep_disabled_integrates_everything():
    m, d, ego = _model()
    sleep = TreeSleep(m, d, SleepConfig(enabled=False), (ego,))
    mujoco.mj_step(m, d, 50)
    assert (d.tree_asleep < 0).all()
    assert sleep.awake_fraction() == 1.0


@pytest.mark.parametrize("bad", [{"tolerance": 0.0}, {"tolerance": float("nan")}, {"tolerance": -1.0},
                                 {"enabled": 1}])
def test_bad_sleep_config_names_the_value(bad):
    with pytest.raises(ValueError, match="SleepConfig"):
        SleepConfig(**bad)


def test_environment_rejects_a_bad_sleep_argument():
    import tasks

    with pytest.raises(ValueError, match="sleep must be a SleepConfig"):
        tasks.load("free_drive", sleep="off")


def test_parked_fleet_sleeps_in_a_task_and_same_seed_same_run():
    import tasks
    from agents.drivers import make_driver

    runs = []
    for _ in range(2):
        env = tasks.load("car_following", seed=3)
        drv = make_driver("expert")
        ts = env.reset()
        drv.reset(env)
        for _ in range(40):
            ts = env.step(drv.act(ts))
        runs.append((env.physics.data.qpos.copy(), env.sleep.awake_fraction()))
    assert np.array_equal(runs[0][0], runs[1][0])
    assert runs[0][1] < 1.0, "the parked cars of the fleet pool should sleep"


def _crowd_driven(steps: int, radius_m: float):
    """The two-pedestrian crowd task (seed 1) after ``steps`` expert steps, pedestrians simulated within
    ``radius_m`` of the bus."""
    from agents.drivers import make_driver
    from tasks.scenarios.crowd import crowd_environment

    env = crowd_environment(0, 2, seed=1, pedestrian_physics_radius_m=radius_m)
    drv = make_driver("expert")
    ts = env.reset()
    drv.reset(env)
    for _ in range(steps):
        ts = env.step(drv.act(ts))
    return env


def test_far_pedestrians_are_dormant_and_follow_their_script():
    env = _crowd_driven(60, 5.0)
    peds = env.task.pedestrians
    assert all(p.dormant for p in peds)
    for p in peds:  # placed at the scripted pose at least once a second: within a second's walk
        err = np.hypot(*(p.pelvis_pose(env.physics)[:2] - p.position()))
        assert err < 2.0, err
    # simulated again: far-away limit off
    env2 = _crowd_driven(10, float("inf"))
    assert not any(p.dormant for p in env2.task.pedestrians)


def test_a_dormant_pedestrians_lazy_motion_gives_the_full_blocks_numbers(monkeypatch):
    """A dormant pedestrian evaluates its motion only where a refresh reads it; every sample it reads must
    be the one the full block (what an awake pedestrian plays) has at that step, to the bit."""
    from unicve_sim.entities.pedestrian import Pedestrian

    compute, sample = Pedestrian._compute_block, Pedestrian._block_sample
    full: dict[int, tuple] = {}
    checked = []

    def compute_both(self, h, time, dt, n=200, lazy=False):
        ref = compute(self, h, time, dt, n, lazy=False) if lazy else None
        blk = compute(self, h, time, dt, n, lazy=lazy)
        if lazy:
            full[id(blk)] = (blk, ref)
        return blk

    def sample_checked(self, h, blk, k):
        root_cmd, ctrl = sample(self, h, blk, k)
        if id(blk) in full:
            ref = full[id(blk)][1]
            assert np.array_equal(root_cmd, ref["root_cmd"][k]) and np.array_equal(ctrl, ref["ctrl"][k])
            assert np.array_equal(blk["root_xy"], ref["root_xy"]) and np.array_equal(blk["heading"], ref["heading"])
            checked.append(k)
        return root_cmd, ctrl

    monkeypatch.setattr(Pedestrian, "_compute_block", compute_both)
    monkeypatch.setattr(Pedestrian, "_block_sample", sample_checked)
    env = _crowd_driven(80, 5.0)
    assert all(p.dormant for p in env.task.pedestrians)
    assert len(checked) >= 10, checked  # two pedestrians, a refresh a second, 8 s


def test_bad_pedestrian_radius_names_the_value():
    from tasks.scenarios.base import ScenarioTaskConfig

    with pytest.raises(ValueError, match="pedestrian_physics_radius_m"):
        ScenarioTaskConfig(route_lanes=("south/f1",), pedestrian_physics_radius_m=-1.0)
