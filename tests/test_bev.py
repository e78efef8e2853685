"""BEV rasters: cell geometry of actor boxes and LiDAR points, the map under the bus, stop-line states."""

from __future__ import annotations

import math

import numpy as np
import pytest

from unicve_sim.constants import Semantic
from unicve_sim.road import AMBER, GREEN, RED, build_town, bus_route
from unicve_sim.sensors.bev import (
    BEV_CHANNELS,
    CHANNEL_INDEX,
    STOP_LEVELS,
    BevRasterizer,
    BevSpec,
    bev_reader,
    render_bev_rgb,
)

NET = build_town(0)
CH = CHANNEL_INDEX


def ego_to_world(ego_pose, xy_ego, yaw_ego=0.0):
    x, y, yaw = ego_pose
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([x + c * xy_ego[0] - s * xy_ego[1], y + s * xy_ego[0] + c * xy_ego[1], yaw + yaw_ego])


def expected_box_cells(spec: BevSpec, centre, half, yaw_rel=0.0) -> set[tuple[int, int]]:
    """Cells whose centre lies in the box (ego frame), plus the cell holding the box centre."""
    xy = spec.cell_centres().reshape(-1, 2)
    c, s = math.cos(yaw_rel), math.sin(yaw_rel)
    dx, dy = xy[:, 0] - centre[0], xy[:, 1] - centre[1]
    inside = (np.abs(c * dx + s * dy) <= half[0]) & (np.abs(-s * dx + c * dy) <= half[1])
    _, w = spec.shape
    cells = {(int(i // w), int(i % w)) for i in np.flatnonzero(inside)}
    r, col = spec.cell_of(np.array(centre))
    cells.add((int(r), int(col)))
    return cells


def marked(raster: np.ndarray, channel: str) -> set[tuple[int, int]]:
    return {(int(r), int(c)) for r, c in zip(*np.nonzero(raster[CH[channel]] > 0.5))}


@pytest.mark.parametrize("ego_pose", [(10.0, -5.0, 0.7), (-250.0, 415.0, math.pi)])
@pytest.mark.parametrize("ego_from_bottom", [0.5, 0.25])
def test_actor_boxes_land_in_their_cells(ego_pose, ego_from_bottom):
    spec = BevSpec(ego_from_bottom=ego_from_bottom)
    bev = BevRasterizer(NET, spec)
    car_ego, car_yaw = (12.3, -4.1), 0.4
    ped_ego = (-3.6, 6.2)
    cone_ego = (0.0, -9.05)
    pose = np.stack([ego_to_world(ego_pose, car_ego, car_yaw), ego_to_world(ego_pose, ped_ego),
                     ego_to_world(ego_pose, cone_ego), ego_to_world(ego_pose, (200.0, 0.0))])
    size = np.array([[4.5, 1.8], [0.4, 0.4], [0.6, 0.6], [4.5, 1.8]])
    kind = np.array([Semantic.VEHICLE, Semantic.PEDESTRIAN, Semantic.OBSTACLE, Semantic.VEHICLE], np.int8)
    ras = bev(ego_pose, actor_pose=pose, actor_size=size, actor_kind=kind)
    assert ras.shape == (len(BEV_CHANNELS), 128, 128) and ras.dtype == np.float32
    car = expected_box_cells(spec, car_ego, (2.25, 0.9), car_yaw)
    assert 20 <= len(car) <= 45  # 4.5 x 1.8 m is ~32 cells of 0.25 m^2
    assert marked(ras, "vehicles") == car  # the far car (200 m ahead) is outside the raster
    # Smaller than a cell: exactly the cell holding its centre.
    r, c = spec.cell_of(np.array(ped_ego))
    assert marked(ras, "pedestrians") == {(int(r), int(c))}
    assert marked(ras, "obstacles") == expected_box_cells(spec, cone_ego, (0.3, 0.3))
    # Where the ego frame puts them: the car ahead-right, the pedestrian behind-left.
    rows = [r for r, _ in car]
    cols = [c for _, c in car]
    _, w = spec.shape
    ego_row = spec.x_front / spec.cell_m
    assert max(rows) < ego_row and min(cols) > w / 2
    r, c = next(iter(marked(ras, "pedestrians")))
    assert r > ego_row and c < w / 2


def test_lidar_points_set_occupancy_and_max_height():
    spec = BevSpec()
    bev = BevRasterizer(NET, spec)
    pts = np.array([[3.2, 1.1, 1.5], [3.3, 1.2, 2.25], [3.2, 1.1, 0.9],  # one cell, three heights
                    [-8.0, -2.0, 0.05],  # a ground return: not an obstacle
                    [100.0, 0.0, 2.0]], np.float32)  # outside the raster
    ras = bev((0.0, 0.0, 0.3), points=pts)
    r, c = spec.cell_of(pts[0, :2])
    assert marked(ras, "lidar_occupancy") == {(int(r), int(c))}
    assert ras[CH["lidar_height"], r, c] == pytest.approx(2.25)
    assert np.count_nonzero(ras[CH["lidar_height"]]) == 1
    with pytest.raises(ValueError, match="points"):
        bev((0.0, 0.0, 0.0), points=np.zeros((3, 2)))


def test_drivable_area_under_the_bus_and_not_beside_the_road():
    import tasks
    from unicve_sim.env import DrivingEnvironment

    task = tasks.make_task("free_drive")
    read = bev_reader(task)
    task.add_task_observable("bev", read)
    env_free = DrivingEnvironment(task, random_state=0, strip_singleton_obs_buffer_dim=True)
    try:
        ts = env_free.reset()
        ras = ts.observation["bev"]
        spec = read.rasterizer.spec
        assert ras.shape == read.rasterizer.shape
        xy = spec.cell_centres()
        under = (xy[..., 0] > -1.5) & (xy[..., 0] < 5.5) & (np.abs(xy[..., 1]) < 1.1)
        assert under.sum() > 50
        assert np.all(ras[CH["drivable"]][under] == 1.0)
        # 25 m to the right of the bus is past the carriageway and the sidewalk.
        beside = (np.abs(xy[..., 0] - 2.0) < 3.0) & (np.abs(xy[..., 1] + 25.0) < 2.0)
        assert np.all(ras[CH["drivable"]][beside] == 0.0)
        # The observable follows the bus: a few steps later the raster is still centred on road.
        for _ in range(5):
            ts = env_free.step(np.array([0.6, 0.0, 0.0]))
        assert np.all(ts.observation["bev"][CH["drivable"]][under] == 1.0)
    finally:
        env_free.close()


def test_stop_line_channel_shows_the_signal_state():
    spec = BevSpec()
    bev = BevRasterizer(NET, spec)
    sl = NET.stop_lines["stop:south/f1"]
    lane = NET.lane(sl.lane)
    ego = lane.path.pose_at(sl.s - 12.0)  # 12 m before the line, looking at it
    line = lane.path.pose_at(sl.s + 0.3)
    c, s = math.cos(ego[2]), math.sin(ego[2])
    d = line[:2] - ego[:2]
    line_ego = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
    r, col = spec.cell_of(line_ego)
    groups = NET.signal_groups
    for state in (RED, AMBER, GREEN):
        states = [GREEN] * len(groups)
        states[groups.index(sl.signal_group)] = state
        ras = bev(ego, signal_groups=groups, signal_states=states)
        stop = ras[CH["stop_lines"]]
        assert stop[r, col] == pytest.approx(STOP_LEVELS[state])
        # The line spans the lane: cells across it carry the same level, nothing else is lit ahead.
        assert np.count_nonzero(np.isclose(stop[r - 1:r + 2], STOP_LEVELS[state])) >= 6
    # The opposite approach (same group j1_ns) is lit too; the east-west approaches follow j1_ew.
    states = [RED if g == "j1_ns" else GREEN for g in groups]
    ras = bev((0.0, 0.0, 0.0), signal_groups=groups, signal_states=states)
    levels = {round(float(v), 3) for v in np.unique(ras[CH["stop_lines"]])}
    assert levels == {0.0, round(STOP_LEVELS[RED], 3), round(STOP_LEVELS[GREEN], 3)}
    with pytest.raises(ValueError, match="signal state"):
        bev(ego, signal_groups=groups, signal_states=[7] * len(groups))
    with pytest.raises(ValueError, match="unknown signal group"):
        bev(ego, signal_groups=("nope",), signal_states=[RED])


def test_route_start_map_layers_and_picture():
    bev = BevRasterizer(NET, BevSpec(ego_from_bottom=0.25))
    pose = bus_route(NET).pose_at(480.0)  # beside the bus stop bay on the west arterial
    ras = bev(pose, signal_groups=NET.signal_groups, signal_states=[RED] * len(NET.signal_groups))
    assert 0.15 < ras[CH["drivable"]].mean() < 0.6
    assert 0.01 < ras[CH["lane_lines"]].mean() < 0.2
    img = render_bev_rgb(ras, scale=2, ego_box=(-1.5, 5.5, -1.1, 1.1), spec=bev.spec)
    assert img.shape == (256, 256, 3) and img.dtype == np.uint8
    assert len(np.unique(img.reshape(-1, 3), axis=0)) >= 4
    with pytest.raises(ValueError, match="raster"):
        render_bev_rgb(ras[:3])


@pytest.mark.parametrize("kwargs, word", [
    ({"cell_m": 0.0}, "cell_m"), ({"length_m": 63.3}, "length_m"), ({"ego_from_bottom": 1.0}, "ego_from_bottom"),
    ({"map_cell_m": 1.0}, "map_cell_m"), ({"supersample": 0}, "supersample"),
    ({"occupancy_min_height_m": float("nan")}, "occupancy_min_height_m"),
])
def test_bad_spec_is_rejected_by_name(kwargs, word):
    with pytest.raises(ValueError, match=word):
        BevSpec(**kwargs)


def test_bad_poses_and_actor_arrays_are_rejected():
    bev = BevRasterizer(NET)
    with pytest.raises(ValueError, match="ego_pose"):
        bev((0.0, float("nan"), 0.0))
    with pytest.raises(ValueError, match="actor arrays"):
        bev((0.0, 0.0, 0.0), actor_pose=np.zeros((2, 3)), actor_size=np.ones((3, 2)), actor_kind=np.zeros(2))
