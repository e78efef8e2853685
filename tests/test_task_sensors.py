"""All sensor families on inside a task: shapes, self-exclusion, current-step reads, seeded noise."""

from __future__ import annotations

import numpy as np
import pytest

import tasks
from unicve_sim.constants import Semantic


@pytest.fixture(scope="module")
def steps():
    env = tasks.load("free_drive", seed=2, sensors="all")
    out = [env.reset()]
    for _ in range(3):
        out.append(env.step([0.6, 0.0, 0.0]))
    yield env, out
    env.close()


def test_every_family_is_observed(steps):
    _, ts = steps
    obs = ts[-1].observation
    assert obs["lidar_roof_range"].shape == (32, 1024)
    assert obs["lidar_front_range"].shape == (16, 512)
    assert sum(k.startswith("camera_") for k in obs) == 7
    assert obs["camera_front_wide_rgb"].shape == (240, 320, 3)
    assert {"radar_front", "radar_rear", "bev"} <= set(obs)


def test_lidar_sees_the_town_never_the_bus(steps):
    _, ts = steps
    sem = ts[-1].observation["lidar_roof_semantic"]
    assert (sem == Semantic.ROAD).sum() > 1000
    assert (sem == Semantic.BUILDING).sum() > 100
    assert (sem == Semantic.EGO).sum() == 0


def test_cameras_render_the_road(steps):
    _, ts = steps
    img = ts[-1].observation["camera_front_wide_rgb"]
    assert img.std() > 20
    assert img[-60:, 120:200].mean() < 140  # dark asphalt ahead, low in the image


def test_bev_has_drivable_area_under_the_bus(steps):
    from unicve_sim.sensors.bev import BEV_CHANNELS

    _, ts = steps
    bev = ts[-1].observation["bev"]
    drivable = bev[BEV_CHANNELS.index("drivable")]
    h, w = drivable.shape
    assert drivable[h // 2 - 4:h // 2 + 4, w // 2 - 2:w // 2 + 2].mean() > 0.9


def test_sensor_reads_follow_the_bus(steps):
    env, ts = steps
    a = ts[1].observation["lidar_roof_range"]
    b = ts[-1].observation["lidar_roof_range"]
    assert not np.array_equal(a, b)  # the bus moved: every step is a fresh scan


def test_same_seed_same_sensor_noise():
    def scan(seed):
        env = tasks.load("free_drive", seed=seed, sensors=("lidar",))
        env.reset()
        r = env.step([0.0, 1.0, 0.0]).observation["lidar_roof_range"].copy()
        env.close()
        return r

    assert np.array_equal(scan(5), scan(5))
    assert not np.array_equal(scan(5), scan(6))


def test_unknown_sensor_family_is_named():
    with pytest.raises(ValueError, match="unknown sensor family 'sonar'"):
        tasks.load("free_drive", sensors=("sonar",))
