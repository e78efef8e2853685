"""The first task end to end: dm_env conformance, determinism, errors, the path tracker, video."""

from __future__ import annotations

import unittest

import numpy as np
import pytest
from dm_env import test_utils

import tasks
from agents.drivers import PurePursuitDriver, make_driver
from unicve_sim.actions import InvalidActionError
from unicve_sim.metrics import InfractionType
from unicve_sim.runner import DriverError, run_episode


class TestFreeDriveConformance(test_utils.EnvironmentTestMixin, unittest.TestCase):
    """dm_env's conformance tests on free_drive."""

    def make_object_under_test(self):
        return tasks.load("free_drive", seed=1)

    def make_action_sequence(self):
        rng = np.random.default_rng(0)
        for _ in range(30):
            yield np.array([rng.uniform(0, 1), rng.uniform(0, 0.2), rng.uniform(-1, 1)])


def _trajectory(seed: int, steps: int = 40) -> np.ndarray:
    env = tasks.load("free_drive", seed=seed)
    env.reset()
    out = []
    for k in range(steps):
        env.step([0.8, 0.0, 0.3 * np.sin(0.1 * k)])
        out.append(env.physics.data.qpos.copy())
    return np.array(out)


def test_same_seed_is_bit_identical():
    a, b = _trajectory(3), _trajectory(3)
    assert np.array_equal(a, b)


def test_task_registry_and_unknown_names():
    assert "free_drive" in tasks.names()
    with pytest.raises(KeyError, match="valid tasks: .*free_drive"):
        tasks.load("no_such_task")
    with pytest.raises(ValueError, match="valid drivers"):
        make_driver("no_such_driver")


@pytest.mark.parametrize("bad, what", [([np.nan, 0, 0], "throttle"), ([0, 0, 1.5], "steer"),
                                       ([0, -0.1, 0], "brake"), ([0, 0], "shape")])
def test_bad_actions_raise_naming_the_value(bad, what):
    env = tasks.load("free_drive", seed=0)
    env.reset()
    with pytest.raises(InvalidActionError, match=what):
        env.step(bad)


def test_driver_returning_bad_action_gets_a_clear_error():
    class Broken:
        def reset(self, env):
            pass

        def act(self, ts):
            return [0.5, 0.0, float("inf")]

    with pytest.raises(DriverError, match="Broken returned a bad action.*steer"):
        run_episode(tasks.load("free_drive", seed=0), Broken(), max_steps=5)


def test_pure_pursuit_tracks_the_route_and_stops_at_red(full):
    env = tasks.load("free_drive", seed=0)
    steps = None if full else 450  # 45 s: past the J1 stop line (signal offset 0 -> red there)
    max_d = []
    run = run_episode(env, PurePursuitDriver(), max_steps=steps,
                      on_step=lambda ts, a: max_d.append(abs(env.task.world.route_d)))
    r = run.record.result
    assert max(max_d) < 1.0  # stays within a metre of the lane centre
    assert r.infractions.get(InfractionType.RED_LIGHT, 0) == 0
    assert sum(r.infractions.get(t, 0) for t in InfractionType if t.value.startswith("collision")) == 0
    if full:
        assert r.status.value == "completed" and r.driving_score == pytest.approx(100.0)
    else:
        assert r.route_completion > 5.0


def test_video_has_real_frames(tmp_path):
    import imageio.v2 as imageio

    env = tasks.load("free_drive", seed=0)
    path = tmp_path / "clip.mp4"
    run = run_episode(env, PurePursuitDriver(), max_steps=15, video=path)
    assert run.video == path and path.exists()
    frames = [f for f in imageio.get_reader(path)]
    assert len(frames) == 30  # 1.5 s at 20 fps
    f = frames[-1]
    assert f.shape == (360, 640, 3)
    assert f.std() > 20  # not a blank screen
    # The bus (white roof) is in the lower middle of the chase view.
    assert f[200:330, 260:380].mean() > f[:50].mean() * 0.5
    assert not list(tmp_path.glob(".clip*"))  # temp file renamed away
