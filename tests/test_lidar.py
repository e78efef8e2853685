"""LiDAR geometry, semantics, self-exclusion, seeded noise and both ray-casting backends."""

from __future__ import annotations

import dataclasses
import json
import math

import mujoco
import numpy as np
import pytest
from dm_control import mujoco as dm_mujoco

from bench.scenes import bench_scene
from unicve_sim.constants import Semantic, semantic_of_geom_name
from unicve_sim.sensors.lidar import LidarSpec, LidarSuite, default_lidar_suite, lidar_observables
from unicve_sim.sensors.raycast import EmbreeCaster, MultiRayCaster, ray_visible_geoms

BACKENDS = ("embree", "mj_multiRay")


def physics_of(worldbody: str, assets: str = "") -> dm_mujoco.Physics:
    xml = f'<mujoco><asset>{assets}</asset><worldbody>{worldbody}</worldbody></mujoco>'
    physics = dm_mujoco.Physics.from_xml_string(xml)
    physics.forward()
    return physics


def identity_frame(physics):
    return np.zeros(3), np.eye(3)


def probe(position=(0.0, 0.0, 1.0), rpy=(0.0, 0.0, 0.0), steps: int = 1, fov: float = 1e-3, channels: int = 1,
          elevation=(0.0, 0.0), max_range: float = 100.0, **kw) -> LidarSpec:
    """A noise-free unit of a few rays, aimed by its mount rotation."""
    return LidarSpec("probe", channels=channels, azimuth_steps=steps, elevation_min=elevation[0],
                     elevation_max=elevation[1], azimuth_fov=fov, min_range=kw.pop("min_range", 0.0),
                     max_range=max_range, noise_std=kw.pop("noise_std", 0.0), dropout=kw.pop("dropout", 0.0),
                     position=tuple(position), rpy=tuple(rpy), **kw)


def scan_one(physics, spec: LidarSpec, backend: str, ego=identity_frame, seed: int = 0):
    suite = LidarSuite(ego, np.random.default_rng(seed), [spec], backend=backend)
    return suite.scan(physics)[spec.name]


# ------------------------------------------------------------------------------------------ specs
def test_default_suite_has_six_units_with_the_issue_resolutions():
    specs = default_lidar_suite()
    assert [s.name for s in specs] == ["roof", "front", "front_left", "front_right", "rear_left",
                                       "rear_right"]
    assert specs[0].shape == (32, 1024) and specs[0].rate_hz == 10.0
    assert math.isclose(specs[0].azimuth_fov, 2 * math.pi)
    for s in specs[1:]:
        assert s.shape == (16, 512) and math.isclose(s.azimuth_fov, math.pi)
    assert sum(s.n_rays for s in specs) == 73728
    # Mounts sit on the bus body: roof above 2.9 m, near-field units around the 7.0 x 2.2 m footprint.
    assert specs[0].position[2] > 2.9
    for s in specs[1:]:
        x, y, _ = s.position
        assert -1.6 <= x <= 5.6 and abs(y) <= 1.15
    # Corner units look outwards: their optical axis points away from the footprint centre.
    for s in specs[1:]:
        axis = s.mount_rotation()[:, 0]
        outward = np.array(s.position[:2]) - np.array([2.0, 0.0])
        assert axis[:2] @ outward > 0


@pytest.mark.parametrize("field,value", [("channels", 0), ("azimuth_steps", 2.5), ("elevation_min", math.nan),
                                         ("elevation_max", -1.0), ("azimuth_fov", 7.0), ("min_range", -1.0),
                                         ("max_range", 0.1), ("rate_hz", 0.0), ("noise_std", -0.1),
                                         ("dropout", 1.0), ("position", (0.0, 0.0)), ("name", "")])
def test_spec_rejects_bad_values_naming_them(field, value):
    good = {"name": "u", "channels": 4, "azimuth_steps": 8, "elevation_min": -0.2, "elevation_max": 0.2,
            "min_range": 0.2}
    good[field] = value
    with pytest.raises(ValueError, match=field if field != "max_range" else "max_range"):
        LidarSpec(**good)


def test_rate_must_divide_the_control_rate():
    assert probe(rate_hz=5.0).period_steps() == 2
    with pytest.raises(ValueError, match="rate_hz=3"):
        probe(rate_hz=3.0).period_steps()
    with pytest.raises(ValueError, match="rate_hz=20"):
        probe(rate_hz=20.0).period_steps()


def test_ray_directions_follow_rows_and_columns():
    s = LidarSpec("u", 3, 4, -0.3, 0.3, azimuth_fov=math.pi)
    d = s.ray_directions().reshape(3, 4, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0)
    np.testing.assert_allclose(np.arcsin(d[:, 0, 2]), [0.3, 0.0, -0.3])  # row 0 is the highest beam
    az = np.arctan2(d[1, :, 1], d[1, :, 0])
    np.testing.assert_allclose(az, np.pi * (np.arange(4) + 0.5) / 4 - np.pi / 2)


# ---------------------------------------------------------------------------- geometry, exactness
_MESH_ASSET = ('<mesh name="cube" vertex="-0.5 -0.5 -0.5 0.5 -0.5 -0.5 -0.5 0.5 -0.5 0.5 0.5 -0.5 '
               '-0.5 -0.5 0.5 0.5 -0.5 0.5 -0.5 0.5 0.5 0.5 0.5 0.5"/>')
# geom XML at (10, 0, 1), expected first-hit distance from (0, 0, 1) along +x
PRIMITIVES = {
    "box": ('type="box" size="0.5 0.7 0.9"', 9.5),
    "sphere": ('type="sphere" size="0.5"', 9.5),
    "capsule_up": ('type="capsule" size="0.3 0.5"', 9.7),
    "capsule_along": ('type="capsule" size="0.3 0.5" euler="0 90 0"', 9.2),
    "cylinder": ('type="cylinder" size="0.4 0.6"', 9.6),
    "ellipsoid": ('type="ellipsoid" size="0.6 0.3 0.2"', 9.4),
    "mesh": ('type="mesh" mesh="cube"', 9.5),
}


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("moving", [False, True], ids=["static", "moving"])
@pytest.mark.parametrize("shape", sorted(PRIMITIVES))
def test_ray_toward_a_geom_returns_its_distance(backend, moving, shape):
    attrs, expected = PRIMITIVES[shape]
    geom = f'<geom name="vehicle_target" {attrs}/>'
    body = (f'<body pos="10 0 1"><freejoint/>{geom}</body>' if moving
            else f'<body pos="10 0 1">{geom}</body>')
    physics = physics_of(body, _MESH_ASSET)
    scan = scan_one(physics, probe(), backend)
    assert scan.hit[0, 0]
    assert scan.ranges[0, 0] == pytest.approx(expected, abs=1e-4)
    assert scan.labels.tolist() == [Semantic.VEHICLE]
    np.testing.assert_allclose(scan.points[0], [expected, 0.0, 1.0], atol=1e-4)


@pytest.mark.parametrize("moving", [False, True], ids=["static", "moving"])
def test_concave_turned_mesh_uses_its_faces_like_mujoco(moving):
    """A V-shaped shell mesh opening toward the unit: rays reach into the V (faces, not the hull)."""
    verts = "-1 -1 -1  -1 -1 1  1 0 -1  1 0 1  -1 1 -1  -1 1 1"
    faces = "0 2 1  1 2 3  2 4 3  3 4 5"
    joint = "<freejoint/>" if moving else ""
    physics = physics_of(f'<body pos="10 0.5 1">{joint}<geom name="building_v" type="mesh" mesh="v" '
                         f'euler="0 0 20"/></body>',
                         f'<mesh name="v" vertex="{verts}" face="{faces}" inertia="shell"/>')
    spec = probe(steps=64, channels=9, elevation=(-0.1, 0.1), fov=0.4)
    fast, ref = (scan_one(physics, spec, b) for b in BACKENDS)
    assert ref.hit.sum() > 200
    np.testing.assert_array_equal(fast.hit, ref.hit)
    np.testing.assert_allclose(fast.ranges, ref.ranges, atol=1e-4)
    assert ref.ranges.max() > 10.5  # beyond the arms' mouth at x ~ 9: inside the V


@pytest.mark.parametrize("backend", BACKENDS)
def test_oblique_rays_on_round_geoms_are_exact(backend):
    """A fan of rays across a moving sphere and a capsule: distances from the exact primitives."""
    physics = physics_of('<body pos="10 0 1"><freejoint/>'
                         '<geom name="pedestrian_head" type="sphere" size="0.5"/></body>'
                         '<body pos="10 3 1"><freejoint/>'
                         '<geom name="pedestrian_torso" type="capsule" size="0.4 1" euler="90 0 0"/></body>')
    spec = probe(steps=201, fov=math.radians(40.0))
    scan = scan_one(physics, spec, backend)
    az = spec.azimuths()
    d = np.stack([np.cos(az), np.sin(az), np.zeros_like(az)], axis=1)
    # Sphere at (10, 0, 1) with r = 0.5, seen from (0, 0, 1): chord solution.
    c = np.array([10.0, 0.0, 0.0])
    b = d @ c
    disc = b * b - (c @ c - 0.25)
    core = disc > 0.25 * (0.25 * 0.25)  # rays well inside the silhouette (offset < ~0.97 r)
    np.testing.assert_allclose(scan.ranges[0, core], b[core] - np.sqrt(disc[core]), atol=1e-4)
    assert np.all(scan.semantic[0, core] == Semantic.PEDESTRIAN)


@pytest.mark.parametrize("backend", BACKENDS)
def test_planes_infinite_and_bounded_and_one_sided(backend):
    physics = physics_of('<geom name="road_ground" type="plane" size="0 0 1"/>'
                         '<geom name="sidewalk_slab" type="plane" size="2 2 1" pos="5 0 0.5"/>')
    # Beams pitched down by 0.2 rad from 2 m up: they meet z = 0 at 2 / tan(0.2) = 9.87 m (beyond the slab).
    far = scan_one(physics, probe(position=(0, 0, 2), rpy=(0, 0.2, 0)), backend)
    assert far.ranges[0, 0] == pytest.approx(2.0 / math.sin(0.2), abs=1e-3)
    assert far.labels.tolist() == [Semantic.ROAD]
    near = scan_one(physics, probe(position=(0, 0, 2), rpy=(0, 0.4, 0)), backend)  # meets z=0.5 at x=3.7
    assert near.ranges[0, 0] == pytest.approx(1.5 / math.sin(0.4), abs=1e-3)
    assert near.labels.tolist() == [Semantic.SIDEWALK]
    below = scan_one(physics, probe(position=(0, 0, -1), rpy=(0, 0.4, 0)), backend)  # under the road
    assert not below.hit.any()


@pytest.mark.parametrize("backend", BACKENDS)
def test_range_limits(backend):
    physics = physics_of('<geom name="building_wall" type="box" pos="20 0 1" size="0.5 5 5"/>')
    assert scan_one(physics, probe(max_range=25.0), backend).ranges[0, 0] == pytest.approx(19.5, abs=1e-4)
    assert not scan_one(physics, probe(max_range=19.0), backend).hit.any()
    assert not scan_one(physics, probe(min_range=19.6), backend).hit.any()


@pytest.mark.parametrize("backend", BACKENDS)
def test_points_are_in_the_ego_frame_of_a_moved_bus(backend):
    """A bus turned 90 degrees left at (3, 4): its front unit sees a wall 10 m ahead of its nose."""
    physics = physics_of('<body name="bus" pos="3 4 0" euler="0 0 90"><freejoint/>'
                         '<geom name="ego_hull" type="box" size="3.5 1.1 1.3" pos="2 0 1.6" group="2"/>'
                         '</body><geom name="building_a" type="box" pos="3 20 2" size="10 0.5 2"/>')
    spec = probe(position=(5.6, 0.0, 1.0))
    scan = scan_one(physics, spec, backend, ego="bus")
    # wall face at world y = 19.5; nose unit at world y = 4 + 5.6 = 9.6
    assert scan.ranges[0, 0] == pytest.approx(19.5 - 9.6, abs=1e-4)
    np.testing.assert_allclose(scan.points[0], [5.6 + 9.9, 0.0, 1.0], atol=1e-4)
    with pytest.raises(ValueError, match="'nobus'"):
        scan_one(physics, spec, backend, ego="nobus")


# ------------------------------------------------------------------------------- the bench town
@pytest.fixture(scope="module")
def town():
    scene = bench_scene(np.random.default_rng(7), n_buildings=120, ego_pose=(3.0, -1.0, 0.3))
    physics = dm_mujoco.Physics.from_xml_string(scene.xml)
    physics.forward()
    return scene, physics


@pytest.fixture(scope="module")
def town_scans(town):
    scene, physics = town
    specs = [dataclasses.replace(s, noise_std=0.0, dropout=0.0) for s in default_lidar_suite()]
    return {b: LidarSuite(scene.ego_body, np.random.default_rng(0), specs, backend=b).scan(physics)
            for b in BACKENDS}


def test_backends_agree_on_the_town(town_scans):
    fast, ref = town_scans["embree"], town_scans["mj_multiRay"]
    n_rays = n_same_hit = 0
    diffs, same_label = [], []
    for name in fast:
        a, b = fast[name], ref[name]
        n_rays += a.hit.size
        n_same_hit += int(np.sum(a.hit == b.hit))
        both = a.hit & b.hit
        diffs.append(np.abs(a.ranges[both] - b.ranges[both]))
        same_label.append(a.semantic[both] == b.semantic[both])
    diffs = np.concatenate(diffs)
    same_label = np.concatenate(same_label)
    assert len(diffs) > 40000
    assert n_same_hit / n_rays > 0.9995
    assert np.mean(diffs < 0.01) > 0.999
    assert np.median(diffs) < 1e-4
    assert np.mean(same_label) > 0.998


def test_town_has_every_class_and_labels_follow_geom_names(town, town_scans):
    _, physics = town
    model = physics.model.ptr
    seen = set()
    for scan in town_scans["embree"].values():
        for g, label in zip(scan.geom[scan.hit], scan.semantic[scan.hit]):
            assert label == semantic_of_geom_name(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, int(g)))
        seen |= set(np.unique(scan.labels).tolist())
    for cls in (Semantic.ROAD, Semantic.SIDEWALK, Semantic.BUILDING, Semantic.VEHICLE, Semantic.PEDESTRIAN,
                Semantic.OBSTACLE):
        assert cls in seen
    assert Semantic.EGO not in seen and Semantic.NONE not in seen


def test_town_near_field_units_see_the_ground_around_the_bus(town_scans):
    for name in ("front", "front_left", "front_right", "rear_left", "rear_right"):
        scan = town_scans["embree"][name]
        ground = scan.points[scan.labels == Semantic.ROAD]
        assert len(ground) > 1000
        # the steepest beams (-45 deg from 0.75 m) land about 0.75 m from the unit
        assert np.min(scan.ranges[-1][scan.hit[-1]]) == pytest.approx(0.75 * math.sqrt(2), abs=0.05)


# ------------------------------------------------------------------------------ self-exclusion
@pytest.mark.parametrize("backend", BACKENDS)
def test_the_bus_never_sees_itself(backend):
    """Units inside the bus's box: every ray leaves it and meets the world around it."""
    physics = physics_of('<geom name="road_ground" type="plane" size="0 0 1"/>'
                         '<body name="bus" pos="0 0 0"><freejoint/>'
                         '<geom name="ego_hull" type="box" size="3.5 1.1 1.3" pos="2 0 1.6" group="2"/>'
                         '<geom name="ego_mirror" type="sphere" size="0.3" pos="5.6 1.2 2" group="2"/></body>'
                         + "".join(f'<geom name="building_{i}" type="box" pos="{20 * math.cos(a):.3f} '
                                   f'{20 * math.sin(a):.3f} 5" size="2 2 5"/>'
                                   for i, a in enumerate(np.linspace(0, 2 * math.pi, 12, endpoint=False))))
    model = physics.model.ptr
    ego_geoms = {mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, n) for n in ("ego_hull", "ego_mirror")}
    suite = LidarSuite("bus", np.random.default_rng(0), default_lidar_suite(), backend=backend)
    for scan in suite.scan(physics).values():
        assert scan.hit.sum() > 100
        assert not set(np.unique(scan.geom[scan.hit]).tolist()) & ego_geoms
        assert Semantic.EGO not in scan.labels
    # The mask is what keeps it out: with group 2 visible the roof unit's downward beams stop on the roof.
    seeing = LidarSuite("bus", np.random.default_rng(0), default_lidar_suite()[:1], backend=backend,
                        geomgroup=(1, 1, 1, 1, 0, 0)).scan(physics)["roof"]
    assert Semantic.EGO in seeing.labels


def test_visible_geom_filter_matches_mujoco():
    physics = physics_of('<geom name="a" type="box" size="1 1 1" rgba="1 0 0 0"/>'
                         '<geom name="b" type="box" size="1 1 1" group="7"/>'
                         '<geom name="c" type="box" size="1 1 1" group="2"/>'
                         '<geom name="d" type="box" size="1 1 1" material="clear"/>'
                         '<geom name="e" type="box" size="1 1 1" group="3"/>',
                         '<material name="clear" rgba="1 1 1 0"/>')
    model = physics.model.ptr
    assert ray_visible_geoms(model, (1, 1, 0, 1, 0, 0)).tolist() == [False, False, False, False, True]
    assert ray_visible_geoms(model, (0, 0, 0, 0, 0, 1)).tolist() == [False, True, False, False, False]


def test_embree_refuses_geoms_it_cannot_triangulate():
    physics = physics_of('<geom name="road_hills" type="hfield" hfield="h"/>',
                         '<hfield name="h" nrow="3" ncol="3" size="5 5 1 0.1"/>')
    with pytest.raises(ValueError, match="road_hills"):
        EmbreeCaster(physics.model.ptr)
    MultiRayCaster(physics.model.ptr)  # the reference backend handles any geom


# ----------------------------------------------------------------------- noise, dropout, seeding
@pytest.mark.parametrize("backend", BACKENDS)
def test_noise_and_dropout_are_seeded_and_have_the_asked_statistics(backend):
    physics = physics_of('<geom name="building_wall" type="box" pos="0 0 5" size="20 20 0.5"/>')
    clean = probe(position=(0, 0, 0), steps=100, channels=40, elevation=(1.0, 1.4), fov=1.0)
    noisy = dataclasses.replace(clean, noise_std=0.05, dropout=0.2)
    truth = scan_one(physics, clean, backend)
    assert truth.hit.all()
    a = scan_one(physics, noisy, backend, seed=3)
    b = scan_one(physics, noisy, backend, seed=3)
    c = scan_one(physics, noisy, backend, seed=4)
    np.testing.assert_array_equal(a.ranges, b.ranges)
    np.testing.assert_array_equal(a.points, b.points)
    assert not np.array_equal(a.ranges, c.ranges)
    assert a.hit.mean() == pytest.approx(0.8, abs=0.03)
    err = a.ranges[a.hit] - truth.ranges[a.hit]
    assert err.std() == pytest.approx(0.05, rel=0.1)
    assert abs(err.mean()) < 0.01
    # points follow the noisy range along the ray
    np.testing.assert_allclose(np.linalg.norm(a.points, axis=1), a.ranges[a.hit], rtol=1e-5)


def test_rng_must_be_a_generator():
    with pytest.raises(ValueError, match="Generator"):
        LidarSuite(identity_frame, np.random.RandomState(0), [probe()])
    with pytest.raises(ValueError, match="backend"):
        LidarSuite(identity_frame, np.random.default_rng(0), [probe()], backend="optix")


# -------------------------------------------------------------------------- current kinematics
@pytest.mark.parametrize("backend", BACKENDS)
def test_rays_see_the_kinematics_of_the_current_step(backend):
    physics = physics_of('<body name="car" pos="10 0 1"><freejoint/>'
                         '<geom name="vehicle_car" type="box" size="0.5 1 1"/></body>'
                         '<body name="walker" mocap="true" pos="10 5 1">'
                         '<geom name="pedestrian_w" type="sphere" size="0.5"/></body>')
    side = dataclasses.replace(probe(rpy=(0, 0, math.atan2(5, 10))), name="side")
    suite = LidarSuite(identity_frame, np.random.default_rng(0), [probe(), side], backend=backend)
    first = suite.scan(physics)
    assert first["probe"].ranges[0, 0] == pytest.approx(9.5, abs=1e-4)
    physics.data.qpos[0] = 6.0  # car moves 4 m closer
    physics.data.mocap_pos[0] = (20.0, 10.0, 1.0)  # walker twice as far along the same bearing
    stale = suite.scan(physics)
    assert stale["probe"].ranges[0, 0] == pytest.approx(9.5, abs=1e-4)  # geom_xpos not yet recomputed
    mujoco.mj_kinematics(physics.model.ptr, physics.data.ptr)
    fresh = suite.scan(physics)
    assert fresh["probe"].ranges[0, 0] == pytest.approx(5.5, abs=1e-4)
    assert fresh["side"].ranges[0, 0] == pytest.approx(math.hypot(20, 10) - 0.5, abs=1e-4)


def test_caster_follows_a_recompiled_model():
    suite = LidarSuite(identity_frame, np.random.default_rng(0), [probe()])
    near = physics_of('<geom name="building_a" type="box" pos="5 0 1" size="0.5 1 1"/>')
    far = physics_of('<geom name="building_a" type="box" pos="8 0 1" size="0.5 1 1"/>')
    assert suite.scan(near)["probe"].ranges[0, 0] == pytest.approx(4.5, abs=1e-4)
    assert suite.scan(far)["probe"].ranges[0, 0] == pytest.approx(7.5, abs=1e-4)


# ----------------------------------------------------------------------------------- observables
def test_composer_observables_read_one_scan_per_step():
    from dm_control import composer

    class Probe(composer.Task):
        def __init__(self):
            self._arena = composer.Arena()
            wb = self._arena.mjcf_model.worldbody
            wb.add("geom", name="road_ground", type="plane", size=(0, 0, 1))
            car = wb.add("body", name="car", pos=(12, 0, 0.6))
            car.add("freejoint")
            car.add("geom", name="vehicle_car", type="box", size=(2, 1, 0.6), group=1)
            self.suite = LidarSuite(identity_frame, np.random.default_rng(0), default_lidar_suite())
            self._obs = lidar_observables(self.suite, point_units=("roof",), image_units=("roof", "front"))
            for obs in self._obs.values():
                obs.enabled = True
            self.set_timesteps(control_timestep=0.1, physics_timestep=0.005)

        @property
        def root_entity(self):
            return self._arena

        @property
        def task_observables(self):
            return self._obs

        def get_reward(self, physics):
            return 0.0

    task = Probe()
    env = composer.Environment(task, random_state=0, strip_singleton_obs_buffer_dim=True)
    calls = []
    scan = task.suite.scan
    task.suite.scan = lambda physics: calls.append(1) or scan(physics)
    ts = env.reset()
    assert set(ts.observation) == {"lidar_roof_range", "lidar_roof_semantic", "lidar_front_range",
                                   "lidar_front_semantic", "lidar_roof_points"}
    assert ts.observation["lidar_roof_range"].shape == (32, 1024)
    assert ts.observation["lidar_roof_range"].dtype == np.float32
    assert ts.observation["lidar_front_semantic"].dtype == np.uint8
    assert ts.observation["lidar_roof_points"].shape == (32, 1024, 3)
    assert len(calls) == 1
    ts = env.step(np.zeros(0))
    assert len(calls) == 2  # one scan per control step for all five observables
    sem = ts.observation["lidar_front_semantic"]
    assert Semantic.VEHICLE in sem and Semantic.ROAD in sem
    spec = env.observation_spec()
    assert spec["lidar_roof_points"].shape == (32, 1024, 3)


def test_lidar_observables_reject_unknown_units():
    suite = LidarSuite(identity_frame, np.random.default_rng(0), [probe()])
    with pytest.raises(ValueError, match="'roof'"):
        lidar_observables(suite)


# ----------------------------------------------------------------------------------------- bench
def test_bench_runs_and_writes_its_report(tmp_path):
    from bench import bench_lidar

    out = tmp_path / "lidar.json"
    report = bench_lidar.main(["--json", str(out), "--repeats", "1", "--buildings", "40", "--no-pin"])
    saved = json.loads(out.read_text())
    assert saved["n_rays"] == 73728
    for key in ("embree", "mj_multiRay"):
        assert saved["backends"][key]["ms_per_scan_median"] > 0
    assert saved["agreement"]["same_hit_fraction"] > 0.999
    assert report["target_ms"] == 33.0
    assert isinstance(saved["target_met"], bool)
