"""The simulated minibus: physical bounds from the vehicle report, model conventions, control API."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
from dm_control import composer, mjcf
from dm_env import specs

from unicve_sim.actions import InvalidActionError
from unicve_sim.constants import (
    CONTROL_TIMESTEP,
    GROUP_EGO,
    N_SUBSTEPS,
    PHYSICS_TIMESTEP,
    Semantic,
    semantic_of_geom_name,
)
from unicve_sim.entities import FlatGround, Minibus, MinibusSpec
from unicve_sim.entities.minibus import ASSET_DIR, ackermann_angles
from unicve_sim.vehicle_report import FlatTrack, fit_circle, write_vehicle_report


@pytest.fixture(scope="module")
def report(tmp_path_factory) -> dict:
    path = tmp_path_factory.mktemp("report") / "vehicle.json"
    written = write_vehicle_report(path)
    loaded = json.loads(path.read_text())
    assert loaded.keys() == written.keys()
    return loaded


@pytest.fixture()
def track() -> FlatTrack:
    return FlatTrack()


# ------------------------------------------------------------------------------------ physical bounds
def test_braking_deceleration_is_a_buses(report) -> None:
    assert 4.0 <= report["braking_mean_decel_mps2"] <= 9.0
    # Distance and deceleration agree: d = v^2 / (2 a) from 10 m/s.
    assert report["braking_distance_10_m"] == pytest.approx(100.0 / (2 * report["braking_mean_decel_mps2"]))


def test_low_speed_turn_follows_ackermann_geometry(report) -> None:
    kinematic = report["kinematic_turn_radius_m"]
    assert kinematic == pytest.approx(4.0 / math.tan(math.radians(35.0)))
    assert abs(report["turn_radius_3mps_m"] - kinematic) <= 0.15 * kinematic
    assert report["turn_speed_mps"] == pytest.approx(3.0, abs=0.1)
    assert report["peak_roll_deg"] < 5.0


def test_bus_rests_upright_with_brake_held(report) -> None:
    assert report["rest_drift_m"] < 0.05
    assert report["rest_roll_deg"] < 2.0 and report["rest_pitch_deg"] < 2.0


def test_governor_caps_top_speed(report) -> None:
    assert report["top_speed_mps"] <= 12.0 + 0.5
    assert report["top_speed_mps"] >= 12.0 - 0.5  # full throttle does reach the governed speed
    assert 3.0 < report["accel_0_10_s"] < 20.0


def test_report_carries_its_spec(report) -> None:
    assert report["spec"] == dataclasses.asdict(MinibusSpec())


def test_governor_follows_the_spec() -> None:
    track = FlatTrack(MinibusSpec(max_speed=6.0))
    track.reset()
    top = 0.0
    for _ in range(150):
        track.control_step([1.0, 0.0, 0.0])
        top = max(top, track.bus.forward_speed(track.physics))
    assert 5.5 <= top <= 6.5


def test_same_actions_give_bit_identical_trajectories() -> None:
    actions = np.random.default_rng(7).uniform([0, 0, -1], [1, 0.3, 1], size=(30, 3))

    def rollout() -> np.ndarray:
        track = FlatTrack()
        track.reset(x=1.0, y=-2.0, yaw=0.3, speed=4.0)
        qpos = []
        for a in actions:
            track.control_step(a)
            qpos.append(track.physics.data.qpos.copy())
        return np.array(qpos)

    first, second = rollout(), rollout()
    assert first.tobytes() == second.tobytes()
    assert np.ptp(first[:, 0]) > 1.0  # it did drive somewhere


def test_brake_holds_on_a_slope(track) -> None:
    grade = 0.03  # tilt gravity instead of the road: same physics, flat test track
    track.physics.model.opt.gravity[:] = [-9.81 * math.sin(math.atan(grade)), 0.0,
                                          -9.81 * math.cos(math.atan(grade))]
    track.reset()
    for _ in range(10):
        track.control_step([0.0, 1.0, 0.0])
    x0 = track.bus.pose(track.physics)[0]
    for _ in range(100):
        track.control_step([0.0, 1.0, 0.0])
    assert abs(track.bus.pose(track.physics)[0] - x0) < 0.03  # soft-constraint creep, under 3 mm/s


def test_full_lock_slalom_at_top_speed_stays_upright(track) -> None:
    track.reset(speed=11.5)
    peak = 0.0
    for i in range(100):
        track.control_step([1.0, 0.0, 1.0 if (i // 10) % 2 == 0 else -1.0])
        peak = max(peak, abs(track.bus.roll_pitch(track.physics)[0]))
    assert np.isfinite(track.physics.data.qpos).all()
    assert math.degrees(peak) < 30.0


def test_brakes_stop_a_rolling_bus_and_release(track) -> None:
    track.reset(speed=5.0)
    for _ in range(20):
        track.control_step([0.0, 1.0, 0.0])
    assert abs(track.bus.forward_speed(track.physics)) < 0.01
    track.control_step([0.0, 0.0, 0.0])
    spin = track.physics.model.dof_frictionloss[track.bus._handles(track.physics).spin_dof]
    np.testing.assert_array_equal(spin, 0.0)


def test_coasting_decelerates_by_rolling_and_air_resistance(track) -> None:
    spec = track.bus.spec
    track.reset(speed=10.0)
    track.control_step([0.0, 0.0, 0.0])
    v0, t0 = track.bus.forward_speed(track.physics), track.time
    for _ in range(10):
        track.control_step([0.0, 0.0, 0.0])
    v1, t1 = track.bus.forward_speed(track.physics), track.time
    decel = (v0 - v1) / (t1 - t0)
    v = 0.5 * (v0 + v1)
    expected = spec.rolling_resistance * 9.81 + 0.5 * spec.air_density * spec.drag_area * v * v / spec.mass
    # Wheels add rotational inertia, so the bus slows slightly less than the point-mass prediction.
    assert 0.8 * expected < decel < 1.05 * expected


# ------------------------------------------------------------------------------- model conventions
def test_all_geoms_are_ego_and_in_the_ego_group(track) -> None:
    physics, bus = track.physics, track.bus
    assert bus.mjcf_model.model == "minibus"
    ids = bus.geom_ids(physics)
    assert len(ids) == len(bus.mjcf_model.find_all("geom")) > 10
    for i in ids:
        name = physics.model.id2name(int(i), "geom")
        assert name.startswith("minibus/ego_"), name
        assert physics.model.geom_group[i] == GROUP_EGO
        assert semantic_of_geom_name(name) == Semantic.EGO
    colliding = [i for i in ids if physics.model.geom_contype[i] or physics.model.geom_conaffinity[i]]
    names = sorted(physics.model.id2name(int(i), "geom") for i in colliding)
    assert names == ["minibus/ego_hull"] + [f"minibus/ego_tyre_{w}" for w in ("fl", "fr", "rl", "rr")]
    for i in colliding:  # collides with the world (contype/conaffinity 1 like every default geom)
        assert physics.model.geom_contype[i] & 1 and physics.model.geom_conaffinity[i] & 1


def test_mass_and_options(track) -> None:
    physics, bus = track.physics, track.bus
    chassis = physics.bind(bus.chassis_body).element_id
    assert physics.model.body_subtreemass[chassis] == pytest.approx(5000.0)
    assert physics.model.opt.timestep == PHYSICS_TIMESTEP
    assert CONTROL_TIMESTEP == pytest.approx(N_SUBSTEPS * PHYSICS_TIMESTEP)
    assert physics.model.opt.integrator == 3  # mjINT_IMPLICITFAST
    assert physics.model.opt.cone == 1  # mjCONE_ELLIPTIC
    # Centre of mass low and between the axles: it must not tip when parked.
    track.reset()
    com = physics.data.subtree_com[chassis]
    assert 0.5 < com[2] < 1.2 and 0.0 < com[0] < bus.spec.wheelbase


def test_chase_camera_sees_the_bus(track) -> None:
    track.reset()
    seg = track.physics.render(48, 64, camera_id="minibus/chase", segmentation=True)[..., 0]
    ego = np.isin(seg, track.bus.geom_ids(track.physics))
    assert 0.05 < ego.mean() < 0.6
    driver = track.physics.render(48, 64, camera_id="minibus/driver", segmentation=True)[..., 0]
    assert not np.isin(driver, track.bus.geom_ids(track.physics)).any()  # nothing of the bus blocks the view


def test_sensor_sites_can_be_added_to_the_chassis() -> None:
    arena, bus = FlatGround(), Minibus()
    bus.chassis_body.add("site", name="roof_lidar", pos=(2.0, 0.0, 3.0), group=5)
    arena.add_free_entity(bus)
    physics = mjcf.Physics.from_mjcf_model(arena.mjcf_model)
    bus.set_pose(physics, 10.0, 5.0, math.pi / 2)
    np.testing.assert_allclose(physics.named.data.site_xpos["minibus/roof_lidar"], [10.0, 7.0, 3.0], atol=1e-9)


def test_committed_meshes_match_the_script(tmp_path) -> None:
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_mesh", ASSET_DIR / "make_mesh.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    for path in module.write_meshes(tmp_path):
        committed = ASSET_DIR / path.name
        assert committed.read_bytes() == path.read_bytes(), f"{committed} is stale: rerun make_mesh.py"
        assert committed.stat().st_size < 300_000


# ------------------------------------------------------------------------------------- control API
def test_ackermann_wheels_share_one_turning_centre() -> None:
    spec = MinibusSpec()
    for steer in (0.2, 0.7, 1.0, -0.5, -1.0):
        left, right = ackermann_angles(spec, steer)
        radius = spec.wheelbase / math.tan(steer * spec.max_steer)  # rear-axle centre, signed (left +)
        assert spec.wheelbase / math.tan(left) == pytest.approx(radius - 0.5 * spec.track)
        assert spec.wheelbase / math.tan(right) == pytest.approx(radius + 0.5 * spec.track)
        assert abs(left) > abs(right) if steer > 0 else abs(right) > abs(left)
    assert ackermann_angles(spec, 0.0) == (0.0, 0.0)


def test_apply_action_rejects_bad_input_and_changes_nothing(track) -> None:
    track.reset(speed=2.0)
    physics = track.physics
    track.bus.apply_action(physics, [0.4, 0.2, 0.5])
    ctrl = physics.data.ctrl.copy()
    friction = physics.model.dof_frictionloss.copy()
    for bad in ([0.4, float("nan"), 0.0], [0.0, 0.0, 1.5], [1.0, 0.0]):
        with pytest.raises(InvalidActionError):
            track.bus.apply_action(physics, bad)
    np.testing.assert_array_equal(physics.data.ctrl, ctrl)
    np.testing.assert_array_equal(physics.model.dof_frictionloss, friction)


def test_steering_turns_the_right_way(track) -> None:
    track.reset(speed=3.0)
    for _ in range(20):
        track.control_step([0.1, 0.0, 0.5])
    assert track.bus.yaw_rate(track.physics) > 0.1  # positive steer turns left (counter-clockwise)
    track.reset(speed=3.0)
    for _ in range(20):
        track.control_step([0.1, 0.0, -0.5])
    assert track.bus.yaw_rate(track.physics) < -0.1


def test_set_pose_and_state_readers_agree(track) -> None:
    physics, bus = track.physics, track.bus
    track.reset(x=3.0, y=-4.0, yaw=2.0, speed=5.0)
    np.testing.assert_allclose(bus.pose(physics), [3.0, -4.0, 2.0], atol=1e-12)
    assert bus.forward_speed(physics) == pytest.approx(5.0)
    np.testing.assert_allclose(bus.velocity(physics), [5.0 * math.cos(2.0), 5.0 * math.sin(2.0)])
    assert bus.yaw_rate(physics) == 0.0
    np.testing.assert_allclose(bus.roll_pitch(physics), [0.0, 0.0], atol=1e-12)
    spin = physics.data.qvel[bus._handles(physics).spin_dof]
    np.testing.assert_allclose(spin, 5.0 / bus.spec.wheel_radius)
    track.control_step([0.05, 0.0, 0.0])  # rolls on without a jolt
    assert bus.forward_speed(physics) == pytest.approx(5.0, abs=0.05)


@pytest.mark.parametrize("kwargs,word", [({"x": float("nan")}, "x"), ({"yaw": "north"}, "yaw"),
                                         ({"speed": -1.0}, "speed"), ({"y": np.array([1.0, 2.0])}, "y")])
def test_set_pose_names_bad_values(track, kwargs, word) -> None:
    args = {"x": 0.0, "y": 0.0, "yaw": 0.0, "speed": 0.0} | kwargs
    with pytest.raises(ValueError, match=word):
        track.bus.set_pose(track.physics, **args)


def test_substep_hook_is_idempotent(track) -> None:
    physics, bus = track.physics, track.bus
    track.reset(speed=8.0)
    bus.apply_action(physics, [0.0, 0.0, 0.0])
    bus.before_substep(physics)
    once = physics.data.xfrc_applied.copy()
    bus.before_substep(physics)
    np.testing.assert_array_equal(physics.data.xfrc_applied, once)
    chassis = physics.bind(bus.chassis_body).element_id
    force = once[chassis, :3]
    assert force[0] < 0 and abs(force[1]) < 1e-9  # resists forward motion along +x


def test_composer_environment_drives_the_bus_like_the_test_track() -> None:
    """Composer calls the substep hook itself; the result matches the hand-stepped test track."""

    class Drive(composer.Task):
        def __init__(self) -> None:
            self._arena = FlatGround()
            self.bus = Minibus()
            self._arena.add_free_entity(self.bus)
            self.set_timesteps(control_timestep=CONTROL_TIMESTEP, physics_timestep=PHYSICS_TIMESTEP)

        @property
        def root_entity(self):
            return self._arena

        def action_spec(self, physics):
            return specs.BoundedArray((3,), np.float64, [0, 0, -1], [1, 1, 1])

        def initialize_episode(self, physics, random_state):
            self.bus.set_pose(physics, 0.0, 0.0, 0.0, speed=6.0)

        def before_step(self, physics, action, random_state):
            self.bus.apply_action(physics, action)

        def get_reward(self, physics):
            return 0.0

    task = Drive()
    env = composer.Environment(task, random_state=np.random.RandomState(0))
    env.reset()
    track = FlatTrack()
    track.reset(speed=6.0)
    for action in ([1.0, 0.0, 0.3], [0.5, 0.0, -0.2], [0.0, 0.5, 0.0]) * 4:
        env.step(np.array(action))
        track.control_step(action)
    np.testing.assert_allclose(task.bus.pose(env.physics), track.bus.pose(track.physics), atol=1e-6)
    assert task.bus.forward_speed(env.physics) == pytest.approx(track.bus.forward_speed(track.physics),
                                                                abs=1e-6)


@pytest.mark.parametrize("field,value", [("mass", -1.0), ("wheelbase", 0.0), ("max_steer_deg", 80.0),
                                         ("brake_front_share", 1.5), ("length", float("nan")),
                                         ("track", 2.5), ("rolling_resistance", -0.01), ("mass", True)])
def test_spec_validation_names_field_and_value(field, value) -> None:
    with pytest.raises(ValueError) as info:
        MinibusSpec(**{field: value})
    assert field in str(info.value) and repr(value) in str(info.value)


def test_fit_circle_recovers_a_circle() -> None:
    t = np.linspace(0.0, 5.0, 50)
    centre, radius = fit_circle(np.column_stack([2.0 + 6.0 * np.cos(t), -1.0 + 6.0 * np.sin(t)]))
    np.testing.assert_allclose(centre, [2.0, -1.0], atol=1e-9)
    assert radius == pytest.approx(6.0)
    with pytest.raises(ValueError, match="shape"):
        fit_circle(np.zeros((2, 2)))


def test_mesh_assets_exist() -> None:
    for name in ("body.obj", "windows.obj"):
        path = Path(ASSET_DIR / name)
        assert path.is_file() and 0 < path.stat().st_size < 300_000
