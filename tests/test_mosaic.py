"""The mosaic video: seven camera tiles, the BEV panel, the HUD; the sensor copy renders what the env holds."""

from __future__ import annotations

import numpy as np
import pytest

from unicve_sim.render.mosaic import CAMERA_GRID, MosaicConfig, SensorPhysics


@pytest.fixture(scope="module")
def env():
    import tasks

    e = tasks.load("free_drive", seed=3)
    yield e
    e.close()


def read_frames(path) -> list[np.ndarray]:
    import imageio.v2 as imageio

    reader = imageio.get_reader(path)
    try:
        return [np.asarray(f) for f in reader]
    finally:
        reader.close()


def test_short_mosaic_video_has_the_layout_and_live_panels(env, tmp_path, full):
    from agents.drivers import make_driver
    from unicve_sim.runner import run_episode

    steps = 40 if full else 6
    cfg = MosaicConfig()
    path = tmp_path / "mosaic.mp4"
    run = run_episode(env, make_driver("pure_pursuit"), video=path, video_config=cfg, max_steps=steps)
    assert run.video == path and path.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mosaic.mp4"]  # no temp file left behind
    frames = read_frames(path)
    assert len(frames) == steps + 1  # one frame after reset, one per control step
    w, h = cfg.frame_size
    assert (w, h) == (1280, 720)
    cw, ch = cfg.camera_width, cfg.camera_height
    last = frames[-1].astype(np.int32)
    assert last.shape == (h, w, 3)
    for name, (r, c) in CAMERA_GRID.items():
        tile = last[r * ch + 20:(r + 1) * ch - 4, c * cw + 4:(c + 1) * cw - 4]
        assert tile.std() > 12, f"camera tile {name} looks blank"
    # The front cameras see the road ahead: dark grey asphalt in the lower half of the front view.
    r, c = CAMERA_GRID["front_wide"]
    lower = last[r * ch + ch // 2:(r + 1) * ch, c * cw:(c + 1) * cw]
    assert _share(lower, lambda p: (p.max(-1) - p.min(-1) < 18) & (p.max(-1) < 90)) > 0.3
    bev = last[:, 3 * cw:]
    assert bev.shape == (720, 320, 3)
    assert _share(bev, lambda p: (np.abs(p - (72, 72, 78)).max(-1) < 18)) > 0.05  # drivable area
    # The bus's outline sits where the ego frame puts it: 30 % of the panel from the bottom, centred.
    k = cfg.bev_scale / cfg.bev.cell_m
    r0, c0 = int(cfg.bev.x_front * k), int(cfg.bev.y_left * k)
    around = bev[r0 - int(6 * k):r0 + int(2 * k), c0 - int(2 * k):c0 + int(2 * k)]
    assert _share(around, lambda p: (p[..., 1] > 180) & (p[..., 0] < 150) & (p[..., 2] < 170)) > 0.02
    hud, metrics = last[2 * ch:, :cw], last[2 * ch:, 2 * cw:3 * cw]
    for panel in (hud, metrics):
        assert _share(panel, lambda p: p.min(-1) > 200) > 0.005  # white text on the dark panel
    # The HUD follows the episode (time and speed change from frame to frame); over 40 steps the bus
    # also moves far enough to change the front view.
    first = frames[0].astype(np.int32)
    assert np.abs(first[2 * ch:, :cw] - hud).max() > 100
    if full:
        assert np.abs(first[:ch, cw:2 * cw] - last[:ch, cw:2 * cw]).mean() > 2.0


def _share(img: np.ndarray, test) -> float:
    return float(np.mean(test(img.astype(np.int32))))


def test_background_rendering_writes_the_same_frames_as_rendering_in_line(tmp_path):
    """The recorder that renders on its own threads (a private copy of the physics, cameras and LiDAR
    side by side, the encoder fed from there) writes the very frames of the in-line recorder."""
    import tasks
    from agents.drivers import make_driver
    from unicve_sim.actions import validate_action
    from unicve_sim.render.mosaic import MosaicRecorder

    env = tasks.load("car_following", seed=2)
    frames, busy = {}, {}
    try:
        for background in (False, True):
            driver = make_driver("expert")
            ts = env.reset(seed=2)
            driver.reset(env)
            path = tmp_path / f"bg_{background}.mp4"
            rec = MosaicRecorder(path, MosaicConfig(seed=4), env, driver, background=background)
            assert rec.renderer.sensors.mirror is background  # in the background: its own copy
            rec.capture()
            for _ in range(4):
                ts = env.step(validate_action(driver.act(ts)))
                rec.capture()
            assert rec.close() == path
            frames[background], busy[background] = read_frames(path), rec.cpu_s
    finally:
        env.close()
    assert len(frames[True]) == len(frames[False]) == 5
    assert all(np.array_equal(a, b) for a, b in zip(frames[True], frames[False]))
    assert all(busy[True][k] > 0 for k in ("cameras", "lidar", "compose", "encode"))


def test_background_render_errors_reach_the_caller_and_leave_no_file(env, tmp_path):
    from unicve_sim.render.mosaic import MosaicRecorder

    env.reset()
    path = tmp_path / "broken.mp4"
    rec = MosaicRecorder(path, MosaicConfig(), env)

    def broken(*a, **k):
        raise RuntimeError("camera failure")

    rec.renderer.render_cameras = broken
    rec.capture()
    with pytest.raises(RuntimeError, match="camera failure"):
        rec.capture()  # the first frame's error surfaces at the next capture (or at close)
        rec.close()
    rec.abort()
    assert list(tmp_path.iterdir()) == []


def test_tasks_mount_the_rig_so_the_mosaic_renders_directly():
    """Every task mounts the seven cameras, so the mosaic renders the task's own model (no copy)."""
    import tasks
    from unicve_sim.sensors.cameras import default_camera_rig

    env = tasks.load("free_drive", seed=1)
    try:
        env.reset()
        direct = SensorPhysics(env, default_camera_rig(96, 72))
        assert not direct.mirror
    finally:
        env.close()


def test_cli_run_writes_a_mosaic(tmp_path):
    from unicve_sim.cli import _video_config, run_many

    path = tmp_path / "run.mp4"
    runs, _ = run_many("free_drive", "pure_pursuit", 0, 1, video=str(path), layout="mosaic", progress=False,
                       max_steps=2)
    assert runs[0].video == path and len(read_frames(path)) == 3
    assert isinstance(_video_config("mosaic"), MosaicConfig)
    with pytest.raises(ValueError, match="layout 'tiles'"):
        _video_config("tiles")


@pytest.mark.parametrize("kwargs, word", [({"camera_width": 0}, "camera_width"), ({"fps": 2.5}, "fps"),
                                          ({"camera_width": 330}, "multiple of 16")])
def test_bad_mosaic_config_is_rejected(kwargs, word):
    with pytest.raises(ValueError, match=word):
        MosaicConfig(**kwargs)
