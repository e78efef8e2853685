"""Camera rig: calibration against rendered pixels, metric depth, semantic labels, the tiled renderer.

The scene is a tiny town: a dark finite road, a wall (building) ahead of the bus, a car box and a
pedestrian capsule in view, and small emissive spheres at known world points. The bus is an ego box
posed away from the origin with a yaw, so the ego->world chain of the extrinsics is exercised too.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from dm_control import composer, mjcf

from unicve_sim.constants import GROUP_EGO, GROUP_PEDESTRIAN, GROUP_STATIC, GROUP_VEHICLE, Semantic
from unicve_sim.sensors.camera_renderer import (
    CameraFrameCache,
    CameraRenderer,
    RenderQuality,
    camera_observables,
)
from unicve_sim.sensors.cameras import (
    PEDESTRIAN_VIEWS,
    CameraIntrinsics,
    CameraSpec,
    attach_cameras,
    camera_from_ego,
    default_camera_rig,
    ego_from_camera,
    intrinsics,
    invert_transform,
    project_points,
    world_from_camera,
)

EGO_POSE = (3.0, -2.0, math.radians(20.0))  # x, y, yaw of the rear-axle centre in the world
W, H = 320, 240
WALL_EGO_X = 30.0  # the wall's near face, in the ego frame
CAR_EGO = (16.0, -3.0)  # car centre in the ego frame
PED_EGO = (11.0, 3.0)
SPHERES_EGO = [(12.0, 0.0, 2.0), (14.0, 2.5, 3.2), (10.0, -2.0, 1.2)]
SPHERE_R = 0.12


def _ego_to_world(p_ego) -> np.ndarray:
    x, y, yaw = EGO_POSE
    c, s = math.cos(yaw), math.sin(yaw)
    p = np.asarray(p_ego, dtype=float)
    return np.array([x + c * p[0] - s * p[1], y + s * p[0] + c * p[1], p[2] if len(p) > 2 else 0.0])


def _world_from_ego() -> np.ndarray:
    x, y, yaw = EGO_POSE
    t = np.eye(4)
    t[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    t[:2, 3] = (x, y)
    return t


def _rig() -> tuple[CameraSpec, ...]:
    rig = default_camera_rig(W, H)
    # A rolled copy of the wide camera checks the roll convention end to end.
    rolled = rig[0].replace(name="rolled", roll_deg=12.0, yaw_deg=4.0)
    return rig + (rolled,)


def _scene(rig) -> mjcf.RootElement:
    root = mjcf.RootElement(model="camera_test")
    root.visual.quality.shadowsize = 0
    root.visual.quality.offsamples = 0
    root.visual.map.znear = 0.001
    root.visual.map.zfar = 1.0
    root.statistic.extent = 200.0
    wb = root.worldbody
    wb.add("light", name="sun", directional=True, dir=(-0.2, -0.3, -1.0), diffuse=(0.6, 0.6, 0.6),
           castshadow=False)
    wb.add("geom", name="road_surface", type="plane", size=(150, 150, 10), rgba=(0.05, 0.05, 0.05, 1),
           group=GROUP_STATIC)
    yaw = EGO_POSE[2]
    quat = (math.cos(yaw / 2), 0, 0, math.sin(yaw / 2))
    wall_c = _ego_to_world((WALL_EGO_X + 0.5, 0.0, 6.0))
    wb.add("geom", name="building_wall", type="box", pos=wall_c, quat=quat, size=(0.5, 40.0, 6.0),
           rgba=(0.3, 0.3, 0.35, 1), group=GROUP_STATIC)
    car = wb.add("body", name="vehicle_car", pos=_ego_to_world((*CAR_EGO, 0.0)), quat=quat)
    car.add("freejoint")
    car.add("geom", name="vehicle_car_body", type="box", pos=(0, 0, 0.8), size=(2.2, 0.9, 0.6),
            rgba=(0.1, 0.2, 0.6, 1), group=GROUP_VEHICLE)
    ped = wb.add("body", name="pedestrian_p0", pos=_ego_to_world((*PED_EGO, 0.0)))
    ped.add("geom", name="pedestrian_p0_torso", type="capsule", fromto=(0, 0, 0.3, 0, 0, 1.5), size=(0.25,),
            rgba=(0.6, 0.3, 0.2, 1), group=GROUP_PEDESTRIAN)
    glow = root.asset.add("material", name="glow", rgba=(1, 1, 1, 1), emission=1.0)
    for i, p in enumerate(SPHERES_EGO):
        wb.add("geom", name=f"marker_{i}", type="sphere", pos=_ego_to_world(p), size=(SPHERE_R,),
               material=glow, contype=0, conaffinity=0, group=GROUP_STATIC)
    ego = wb.add("body", name="ego", pos=_ego_to_world((0, 0, 0)), quat=quat)
    ego.add("freejoint")
    ego.add("geom", name="ego_box", type="box", pos=(2.0, 0, 1.6), size=(3.5, 1.1, 1.3), rgba=(0.9, 0.9, 0.8, 1),
            group=GROUP_EGO)
    # An invisible collision hull in a visible group must not label pixels.
    ego.add("geom", name="ego_hull", type="box", pos=(2.0, 0, 1.6), size=(3.4, 1.0, 1.2), rgba=(0, 0, 0, 0),
            group=GROUP_EGO)
    attach_cameras(ego, rig)
    return root


@pytest.fixture(scope="module")
def world():
    rig = _rig()
    physics = mjcf.Physics.from_mjcf_model(_scene(rig))
    physics.forward()
    renderer = CameraRenderer(physics, rig, modes=("rgb", "depth", "segmentation", "geom_id"))
    frames = renderer.render(physics)
    yield physics, rig, renderer, frames
    renderer.close()


def _geom_id(physics, name: str) -> int:
    return mujoco.mj_name2id(physics.model.ptr, mujoco.mjtObj.mjOBJ_GEOM, name)


# -------------------------------------------------------------------------------------- rig and calibration
def test_default_rig_has_seven_named_cameras_and_pedestrian_views():
    rig = default_camera_rig()
    names = [s.name for s in rig]
    assert len(rig) == 7 and len(set(names)) == 7
    assert set(PEDESTRIAN_VIEWS) <= set(names)
    assert {"front_wide", "front_narrow", "rear", "left", "right"} <= set(names)
    assert all((s.width, s.height, s.rate_hz) == (320, 240, 10.0) for s in rig)
    by = {s.name: s for s in rig}
    # Left, centre and right really are left, centre and right.
    assert by["front_left"].yaw_deg > by["front_wide"].yaw_deg > by["front_right"].yaw_deg
    assert by["front_narrow"].fovy_deg < by["front_wide"].fovy_deg


def test_intrinsics_from_fovy_and_resolution():
    k = intrinsics(CameraSpec("c", (0, 0, 1), fovy_deg=90.0, width=640, height=480))
    assert k.fy == pytest.approx(240.0) and k.fx == pytest.approx(240.0)
    assert (k.cx, k.cy) == (319.5, 239.5)
    assert k.matrix.shape == (3, 3)


def test_extrinsics_round_trip_and_axes():
    spec = CameraSpec("c", (1.0, 2.0, 3.0), yaw_deg=90.0, pitch_deg=-10.0)
    t = ego_from_camera(spec)
    assert np.allclose(t @ camera_from_ego(spec), np.eye(4))
    # Optical z (forward) of a camera yawed 90 degrees points along ego +y, tilted down.
    fwd = t[:3, 2]
    assert fwd[1] > 0.98 and fwd[2] < 0 and abs(fwd[0]) < 1e-9
    assert np.allclose(t[:3, 3], (1, 2, 3))


@pytest.mark.parametrize("bad", [{"fovy_deg": 0.0}, {"fovy_deg": 180.0}, {"width": 0}, {"height": 2.5},
                                 {"rate_hz": 0.0}, {"znear": 0.0}, {"zfar": 0.01}, {"yaw_deg": math.nan},
                                 {"position": (0, 0)}, {"name": "a/b"}, {"pitch_deg": 95.0}])
def test_camera_spec_rejects_bad_values(bad):
    kwargs = {"name": "c", "position": (0.0, 0.0, 1.0)}
    kwargs.update(bad)
    with pytest.raises(ValueError):
        CameraSpec(**kwargs)


def test_attached_cameras_match_spec_extrinsics(world):
    """MuJoCo's compiled camera pose equals world_from_ego x ego_from_camera for every spec."""
    physics, rig, _, _ = world
    for spec in rig:
        mj = world_from_camera(physics.model.ptr, physics.data.ptr, spec.name)
        ours = _world_from_ego() @ ego_from_camera(spec)
        assert np.allclose(mj, ours, atol=1e-6), spec.name


def test_known_points_project_to_rendered_pixels(world):
    """Centroids of the emissive spheres' pixels sit on the pinhole projection of their centres."""
    physics, rig, _, frames = world
    centres = np.array([_ego_to_world(p) for p in SPHERES_EGO])
    checked = 0
    for spec in rig:
        if spec.name not in ("front_wide", "rolled", "front_left", "front_narrow"):
            continue
        ids = frames[spec.name]["geom_id"]
        cam_from_world = invert_transform(world_from_camera(physics.model.ptr, physics.data.ptr, spec.name))
        proj = project_points(intrinsics(spec), cam_from_world, centres)
        for i in range(len(centres)):
            mask = ids == _geom_id(physics, f"marker_{i}")
            if not proj.in_image[i]:
                assert mask.sum() == 0
                continue
            u, v = proj.uv[i]
            margin = 6
            if not (margin < u < spec.width - margin and margin < v < spec.height - margin):
                continue
            assert mask.sum() >= 4, (spec.name, i)
            rows, cols = np.nonzero(mask)
            assert abs(cols.mean() - u) < 1.5 and abs(rows.mean() - v) < 1.5, (spec.name, i, cols.mean(), u,
                                                                              rows.mean(), v)
            # The sphere is emissive white: its pixels are bright in RGB too.
            assert frames[spec.name]["rgb"][mask].min() > 200
            checked += 1
    assert checked >= 5


def test_projection_marks_points_behind_the_camera():
    k = CameraIntrinsics.from_fovy(60.0, 100, 80)
    proj = project_points(k, np.eye(4), np.array([[0.0, 0.0, 5.0], [0.0, 0.0, -5.0], [100.0, 0.0, 1.0]]))
    assert proj.in_front.tolist() == [True, False, True]
    assert proj.in_image.tolist() == [True, False, False]
    assert np.allclose(proj.uv[0], (49.5, 39.5)) and np.isnan(proj.uv[1]).all()


# ------------------------------------------------------------------------------------------------ depth
def test_depth_of_wall_matches_ray_plane_intersection(world):
    """Every wall pixel's depth equals the optical-axis depth of its ray's hit on the wall plane."""
    physics, rig, _, frames = world
    spec = next(s for s in rig if s.name == "front_wide")
    depth, ids = frames["front_wide"]["depth"], frames["front_wide"]["geom_id"]
    wall = ids == _geom_id(physics, "building_wall")
    assert wall.mean() > 0.2
    k = intrinsics(spec)
    t = ego_from_camera(spec)
    v, u = np.nonzero(wall)
    rays = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u, dtype=float)], axis=1)
    # Hit of pos + s * R ray with the plane x_ego = WALL_EGO_X; s is the optical depth (ray z = 1).
    s = (WALL_EGO_X - t[0, 3]) / (rays @ t[0, :3])
    err = np.abs(depth[wall] - s)
    assert np.median(err) < 0.01 and np.mean(err < 0.02) > 0.99 and err.max() < 0.1
    assert 20.0 < np.median(depth[wall]) < 30.0  # the wall is ~24.5 m ahead of the lens


def test_depth_of_empty_sky_reads_zfar(world):
    _, rig, _, frames = world
    spec = next(s for s in rig if s.name == "rear")
    ids = frames["rear"]["geom_id"]
    sky = ids < 0
    assert sky.any()
    assert np.allclose(frames["rear"]["depth"][sky], spec.zfar, rtol=1e-4)


# ----------------------------------------------------------------------------------------- segmentation
def test_segmentation_labels_vehicle_pedestrian_building_road(world):
    physics, rig, _, frames = world
    seg, ids = frames["front_wide"]["segmentation"], frames["front_wide"]["geom_id"]
    assert seg.dtype == np.uint8 and ids.dtype == np.int32
    car = ids == _geom_id(physics, "vehicle_car_body")
    assert car.sum() > 50
    assert np.all(seg[car] == Semantic.VEHICLE)
    assert np.all(car[seg == Semantic.VEHICLE])
    # The projection of the car's centre lands on a VEHICLE pixel.
    spec = next(s for s in rig if s.name == "front_wide")
    proj = project_points(intrinsics(spec), camera_from_ego(spec), np.array([[*CAR_EGO, 0.8]]))
    u, v = np.round(proj.uv[0]).astype(int)
    assert seg[v, u] == Semantic.VEHICLE
    assert np.all(seg[ids == _geom_id(physics, "building_wall")] == Semantic.BUILDING)
    assert np.all(seg[ids == _geom_id(physics, "road_surface")] == Semantic.ROAD)
    ped = frames["front_left"]["segmentation"] == Semantic.PEDESTRIAN
    ped |= frames["front_wide"]["segmentation"] == Semantic.PEDESTRIAN
    assert ped.sum() > 20
    # The alpha-0 hull labels nothing; background is NONE with geom id -1.
    for f in frames.values():
        assert not np.any(f["geom_id"] == _geom_id(physics, "ego_hull"))
        assert np.all(f["segmentation"][f["geom_id"] < 0] == Semantic.NONE)


# --------------------------------------------------------------------------------- renderer behaviour
def test_tiled_renderer_equals_mujoco_renderer(world):
    """Each tile equals a plain mujoco.Renderer frame of the same camera with the same settings."""
    physics, rig, _, _frames = world
    model = physics.model.ptr
    data = physics.data.ptr
    q = RenderQuality()
    model.vis.quality.numquads = q.numquads
    model.vis.quality.numslices = q.numslices
    model.vis.quality.numstacks = q.numstacks
    near = model.vis.map.znear * model.stat.extent
    far = model.vis.map.zfar * model.stat.extent
    specs = [s.replace(znear=near, zfar=far) for s in rig if s.name in ("front_wide", "front_left", "rear")]
    ours = CameraRenderer(physics, specs, modes=("rgb", "depth", "geom_id"))
    out = ours.render(physics)
    ours.close()
    opt = mujoco.MjvOption()
    opt.geomgroup[:] = (1, 1, 1, 1, 0, 0)
    opt.sitegroup[:] = 0
    with mujoco.Renderer(model, H, W) as ref:
        for spec in specs:
            ref.update_scene(data, spec.name, opt)
            rgb = ref.render()
            ref.enable_depth_rendering()
            ref.update_scene(data, spec.name, opt)
            depth = ref.render()
            ref.disable_depth_rendering()
            ref.enable_segmentation_rendering()
            ref.update_scene(data, spec.name, opt)
            seg = ref.render()
            ref.disable_segmentation_rendering()
            diff = np.abs(out[spec.name]["rgb"].astype(int) - rgb.astype(int))
            assert diff.mean() < 0.5 and np.mean(diff > 2) < 0.005, spec.name
            # Depth agrees except, at most, on a few silhouette pixels (lit vs flat pass coverage).
            same = np.isclose(out[spec.name]["depth"], depth, rtol=1e-3, atol=1e-3)
            assert same.mean() > 0.999, spec.name
            ref_ids = np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1)
            hull = _geom_id(physics, "ego_hull")
            ref_ids[ref_ids == hull] = -1
            assert np.mean(out[spec.name]["geom_id"] != ref_ids) < 0.002, spec.name


def test_frustum_culling_changes_no_pixel(world):
    physics, rig, _, frames = world
    plain = CameraRenderer(physics, rig, modes=("rgb", "depth", "segmentation", "geom_id"),
                           frustum_culling=False)
    out = plain.render(physics)
    plain.close()
    for name, f in frames.items():
        for mode, img in f.items():
            assert np.array_equal(img, out[name][mode]), (name, mode)


def test_render_subset_and_shapes(world):
    physics, _, renderer, frames = world
    sub = renderer.render(physics, ["rear", "front_wide"])
    assert set(sub) == {"rear", "front_wide"}
    assert sub["rear"]["rgb"].shape == (H, W, 3) and sub["rear"]["depth"].shape == (H, W)
    assert np.array_equal(sub["rear"]["rgb"], frames["rear"]["rgb"])
    with pytest.raises(ValueError, match="nope"):
        renderer.render(physics, ["nope"])


def test_renderer_rejects_bad_modes_and_mismatched_cameras(world):
    physics, rig, _, _ = world
    with pytest.raises(ValueError, match="infrared"):
        CameraRenderer(physics, rig, modes=("infrared",))
    with pytest.raises(ValueError, match="fovy"):
        CameraRenderer(physics, [rig[0].replace(fovy_deg=33.0)])
    with pytest.raises(ValueError, match="missing"):
        CameraRenderer(physics, [rig[0].replace(name="missing")])
    with pytest.raises(ValueError):
        RenderQuality(geomgroup=(1, 1, 1, 1, 1, 0))


def test_mixed_resolutions_in_one_buffer():
    rig = (CameraSpec("a", (0.0, 0.0, 2.0), width=64, height=48),
           CameraSpec("b", (0.0, 0.0, 2.0), yaw_deg=180.0, width=100, height=30, fovy_deg=30.0))
    root = _scene(rig)
    physics = mjcf.Physics.from_mjcf_model(root)
    with CameraRenderer(physics, rig, modes=("rgb", "depth")) as r:
        out = r.render(physics)
    assert out["a"]["rgb"].shape == (48, 64, 3) and out["b"]["rgb"].shape == (30, 100, 3)
    assert out["b"]["depth"].shape == (30, 100)


# ----------------------------------------------------------------------------------- composer observables
class _Arena(composer.Arena):
    def _build(self, rig):
        super()._build(name="arena")
        root = _scene(rig)
        self._mjcf_root = root


class _Task(composer.Task):
    def __init__(self, rig, cache):
        self._arena = _Arena(rig)
        self._obs = camera_observables(cache)
        for o in self._obs.values():
            o.enabled = True
        self.set_timesteps(control_timestep=0.1, physics_timestep=0.005)

    @property
    def root_entity(self):
        return self._arena

    @property
    def task_observables(self):
        return self._obs

    def get_reward(self, physics):
        return 0.0


def test_composer_observables_render_once_per_step():
    rig = tuple(s.replace(width=64, height=48) for s in default_camera_rig())
    cache = CameraFrameCache(rig, modes=("rgb", "depth"))
    env = composer.Environment(_Task(rig, cache), random_state=np.random.RandomState(0),
                               strip_singleton_obs_buffer_dim=True)
    ts = env.reset()
    at_reset = cache.renders
    assert at_reset >= 1  # composer may also observe once while building the observation spec
    keys = [f"camera_{s.name}_{m}" for s in rig for m in ("rgb", "depth")]
    assert set(keys) <= set(ts.observation)
    assert ts.observation["camera_front_wide_rgb"].shape == (48, 64, 3)
    for _ in range(3):
        ts = env.step(np.zeros(env.action_spec().shape))
    # Fourteen observables, one render per control step.
    assert cache.renders == at_reset + 3
    with CameraRenderer(env.physics, rig, modes=("rgb", "depth")) as direct:
        now = direct.render(env.physics)
    for s in rig:
        assert np.array_equal(ts.observation[f"camera_{s.name}_rgb"], now[s.name]["rgb"])
    cache.close()
    env.close()
