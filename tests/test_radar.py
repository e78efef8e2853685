"""Radar: radial velocity from MuJoCo body velocities, beam/range gating, occlusion, noise, clutter."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from dm_control import mjcf

from unicve_sim.constants import GROUP_EGO, GROUP_PEDESTRIAN, GROUP_VEHICLE, Semantic
from unicve_sim.sensors.radar import (
    DETECTION_DTYPE,
    OBSERVATION_FIELDS,
    EgoPose,
    RadarSpec,
    attach_radars,
    default_radar_rig,
    detections_to_array,
    radar_detections,
    radar_observables,
    radar_targets,
)


def _car(name: str, x: float, y: float, yaw: float = 0.0) -> str:
    q = f"{math.cos(yaw / 2)} 0 0 {math.sin(yaw / 2)}"
    return (f'<body name="vehicle_{name}" pos="{x} {y} 0" quat="{q}"><freejoint/>'
            f'<geom name="vehicle_{name}_body" type="box" pos="0 0 0.7" size="2.25 0.9 0.55" group="{GROUP_VEHICLE}"/>'
            f'</body>')


def _ped(name: str, x: float, y: float) -> str:
    return (f'<body name="pedestrian_{name}" pos="{x} {y} 0"><freejoint/>'
            f'<geom name="pedestrian_{name}_torso" type="capsule" fromto="0 0 0.3 0 0 1.5" size="0.25" '
            f'group="{GROUP_PEDESTRIAN}"/></body>')


def _model(actors: str, ego_yaw: float = 0.0) -> tuple[mujoco.MjModel, mujoco.MjData]:
    q = f"{math.cos(ego_yaw / 2)} 0 0 {math.sin(ego_yaw / 2)}"
    xml = f"""<mujoco><worldbody>
      <geom name="road_surface" type="plane" size="0 0 1"/>
      <body name="ego" quat="{q}"><freejoint/>
        <geom name="ego_hull" type="box" pos="2 0 1.6" size="3.5 1.1 1.3" group="{GROUP_EGO}"/>
      </body>{actors}</worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


def _set_velocity(model, data, body: str, linear=(0, 0, 0), angular=(0, 0, 0)) -> None:
    """Free-joint velocity: linear in the world frame, angular in the body frame."""
    j = model.body(body).jntadr[0]
    adr = model.jnt_dofadr[j]
    data.qvel[adr:adr + 3] = linear
    data.qvel[adr + 3:adr + 6] = angular
    mujoco.mj_forward(model, data)


EXACT = {"range_noise": 0.0, "azimuth_noise_deg": 0.0, "elevation_noise_deg": 0.0, "velocity_noise": 0.0,
             "rcs_noise_db": 0.0, "clutter_rate": 0.0, "detection_probability": 1.0}


def _front(**changes) -> RadarSpec:
    return default_radar_rig()[0].replace(**changes)


def _rear(**changes) -> RadarSpec:
    return default_radar_rig()[1].replace(**changes)


def _of(dets: np.ndarray, model, body: str) -> np.ndarray:
    return dets[dets["body"] == model.body(body).id]


# ------------------------------------------------------------------------------------------ velocity
def test_radial_velocity_of_an_approaching_car_within_noise():
    model, data = _model(_car("a", 60.0, 0.0))
    _set_velocity(model, data, "ego", linear=(10.0, 0, 0))
    _set_velocity(model, data, "vehicle_a", linear=(-8.0, 0, 0))
    pose = EgoPose.from_body(model, data, "ego")
    assert np.allclose(pose.linear_velocity, (10, 0, 0))
    spec = _front(clutter_rate=0.0, detection_probability=1.0)
    rng = np.random.default_rng(3)
    vr = []
    for _ in range(200):
        d = _of(radar_detections(model, data, spec, pose, rng), model, "vehicle_a")
        assert len(d) == 1
        vr.append(d["radial_velocity"][0])
        assert d["semantic"][0] == Semantic.VEHICLE and not d["clutter"][0]
    vr = np.array(vr)
    # Closing at 18 m/s: range rate -18 within the 0.1 m/s noise (mean within 3 sigma / sqrt(n)).
    assert abs(vr.mean() + 18.0) < 3 * spec.velocity_noise / math.sqrt(len(vr)) + 1e-3
    assert 0.7 * spec.velocity_noise < vr.std() < 1.3 * spec.velocity_noise
    # Range to the rear face of the car: 60 - 2.25 - 5.5.
    d = _of(radar_detections(model, data, spec.replace(**EXACT), pose, rng), model, "vehicle_a")
    assert d["range"][0] == pytest.approx(60.0 - 2.25 - 5.5, abs=1e-4)
    assert d["azimuth"][0] == pytest.approx(0.0, abs=1e-6)


def test_ego_yaw_rate_moves_the_sensor():
    """A parked car seen by a turning bus: range rate = -(omega x r_sensor) . line of sight."""
    model, data = _model(_car("a", 35.0, 20.0))
    _set_velocity(model, data, "ego", angular=(0, 0, 0.5))
    pose = EgoPose.from_body(model, data, "ego")
    spec = _front(**EXACT)
    d = _of(radar_detections(model, data, spec, pose, np.random.default_rng(0)), model, "vehicle_a")
    assert len(d) == 1
    az = float(d["azimuth"][0])
    v_sensor = np.array([0.0, 0.5 * 5.5, 0.0])
    expected = -v_sensor @ np.array([math.cos(az), math.sin(az), 0.0])
    assert d["radial_velocity"][0] == pytest.approx(expected, abs=1e-4)
    # The planar snapshot gives the same answer.
    planar = EgoPose.from_planar(0.0, 0.0, 0.0, 0.0, 0.0, 0.5)
    d2 = _of(radar_detections(model, data, spec, planar, np.random.default_rng(0)), model, "vehicle_a")
    assert d2["radial_velocity"][0] == pytest.approx(expected, abs=1e-4)


def test_crossing_car_has_small_radial_velocity_and_moving_ego_sees_it_closing():
    model, data = _model(_car("a", 40.0, 0.0, yaw=math.pi / 2))
    _set_velocity(model, data, "vehicle_a", linear=(0, 12.0, 0))
    spec = _front(**EXACT)
    still = EgoPose.from_body(model, data, "ego")
    d = _of(radar_detections(model, data, spec, still, np.random.default_rng(0)), model, "vehicle_a")
    assert abs(d["radial_velocity"][0]) < 1e-4  # line of sight is perpendicular to its motion
    _set_velocity(model, data, "ego", linear=(5.0, 0, 0))
    moving = EgoPose.from_body(model, data, "ego")
    d = _of(radar_detections(model, data, spec, moving, np.random.default_rng(0)), model, "vehicle_a")
    assert d["radial_velocity"][0] == pytest.approx(-5.0, abs=1e-3)


def test_spinning_target_velocity_at_its_nearest_point():
    """The reported point moves with the body's rotation: check against mj_objectVelocity."""
    model, data = _model(_car("a", 40.0, 8.0))
    _set_velocity(model, data, "vehicle_a", linear=(1.0, -0.5, 0), angular=(0, 0, 1.0))
    spec = _front(**EXACT)
    pose = EgoPose.from_body(model, data, "ego")
    d = _of(radar_detections(model, data, spec, pose, np.random.default_rng(0)), model, "vehicle_a")
    assert len(d) == 1
    b = model.body("vehicle_a").id
    vel = np.zeros(6)
    mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_XBODY, b, vel, 0)
    sensor = np.array(spec.position)
    nearest = np.array([40.0 - 2.25, 8.0 - 0.9, sensor[2]])
    v_point = vel[3:] + np.cross(vel[:3], nearest - data.xpos[b])
    los = (nearest - sensor) / np.linalg.norm(nearest - sensor)
    assert d["range"][0] == pytest.approx(np.linalg.norm(nearest - sensor), abs=1e-4)
    assert d["radial_velocity"][0] == pytest.approx(v_point @ los, abs=1e-4)
    assert abs(v_point @ los - np.array([1.0, -0.5, 0]) @ los) > 0.2  # the spin term matters here


# -------------------------------------------------------------------------------------------- gating
def test_beam_and_range_gating_front_and_rear():
    actors = "".join([
        _car("far_axis", 150.0, 0.0),          # long beam: yes
        _car("beyond", 175.0, 0.0),            # past 160 m: no
        _car("wide_far", 90.0, 55.0),          # ~32 deg at ~100 m: outside both beams
        _car("wide_near", 40.0, 25.0),         # ~33 deg at ~40 m: near beam
        _car("behind_ok", -55.0, 35.0),        # rear: ~33 deg off its boresight at ~63 m
        _car("behind_far", -95.0, 0.0),        # rear: beyond 80 m
        _car("behind_wide", -10.0, 30.0),      # rear: ~70 deg off boresight
    ])
    model, data = _model(actors)
    pose = EgoPose.from_body(model, data, "ego")
    rng = np.random.default_rng(0)
    front = radar_detections(model, data, _front(**EXACT), pose, rng)
    rear = radar_detections(model, data, _rear(**EXACT), pose, rng)
    seen_front = {model.body(int(b)).name for b in front["body"]}
    seen_rear = {model.body(int(b)).name for b in rear["body"]}
    assert seen_front == {"vehicle_far_axis", "vehicle_wide_near"}
    assert seen_rear == {"vehicle_behind_ok"}
    # Every reported detection lies inside its beam and range.
    assert np.all(front["range"] <= 160.0) and np.all(np.abs(rear["azimuth"]) <= math.radians(45.0))


def test_rotated_ego_turns_the_beams():
    model, data = _model(_car("a", 0.0, 60.0), ego_yaw=math.pi / 2)
    pose = EgoPose.from_body(model, data, "ego")
    d = _of(radar_detections(model, data, _front(**EXACT), pose, np.random.default_rng(0)), model, "vehicle_a")
    assert len(d) == 1 and abs(d["azimuth"][0]) < 1e-6


def test_occlusion_by_a_nearer_car():
    model, data = _model(_car("near", 25.0, 0.0) + _car("hidden", 50.0, 0.0))
    pose = EgoPose.from_body(model, data, "ego")
    spec = _front(**EXACT)
    seen = radar_detections(model, data, spec, pose, np.random.default_rng(0))
    assert len(_of(seen, model, "vehicle_near")) == 1 and len(_of(seen, model, "vehicle_hidden")) == 0
    xray = radar_detections(model, data, spec.replace(occlusion=False), pose, np.random.default_rng(0))
    assert len(_of(xray, model, "vehicle_hidden")) == 1


def test_weak_pedestrian_needs_to_be_closer_than_a_car():
    model, data = _model(_ped("far", 130.0, 0.0) + _ped("near", 40.0, -3.0) + _car("far_car", 140.0, 6.0))
    pose = EgoPose.from_body(model, data, "ego")
    d = radar_detections(model, data, _front(**EXACT), pose, np.random.default_rng(0))
    names = {model.body(int(b)).name for b in d["body"]}
    assert names == {"pedestrian_near", "vehicle_far_car"}
    ped = _of(d, model, "pedestrian_near")
    car = _of(d, model, "vehicle_far_car")
    assert ped["semantic"][0] == Semantic.PEDESTRIAN
    assert ped["rcs"][0] < car["rcs"][0] - 10.0


def test_world_body_obstacle_and_ego_exclusion():
    model, data = _model('<geom name="obstacle_cone" type="cylinder" pos="20 0 0.35" size="0.2 0.35" '
                         f'group="{GROUP_VEHICLE}"/>')
    t = radar_targets(model)
    assert len(t) == 1 and t.semantic[0] == Semantic.OBSTACLE
    pose = EgoPose.from_body(model, data, "ego")
    d = radar_detections(model, data, _front(**EXACT), pose, np.random.default_rng(0), targets=t)
    assert len(d) == 1 and d["body"][0] == 0 and d["geom"][0] == model.geom("obstacle_cone").id
    assert d["range"][0] == pytest.approx(20.0 - 0.2 - 5.5, abs=1e-3)


# ----------------------------------------------------------------------------------- noise and clutter
def test_seeded_scans_are_reproducible():
    model, data = _model(_car("a", 50.0, 3.0) + _ped("p", 20.0, -2.0))
    pose = EgoPose.from_body(model, data, "ego")
    spec = _front(clutter_rate=4.0)
    a = radar_detections(model, data, spec, pose, np.random.default_rng(42))
    b = radar_detections(model, data, spec, pose, np.random.default_rng(42))
    c = radar_detections(model, data, spec, pose, np.random.default_rng(43))
    assert a.dtype == DETECTION_DTYPE
    assert np.array_equal(a, b)
    assert not (len(a) == len(c) and np.array_equal(a, c))


def test_range_noise_statistics():
    model, data = _model(_car("a", 40.0, 0.0))
    pose = EgoPose.from_body(model, data, "ego")
    spec = _front(clutter_rate=0.0, detection_probability=1.0, range_noise=0.25)
    rng = np.random.default_rng(7)
    r = np.concatenate([_of(radar_detections(model, data, spec, pose, rng), model, "vehicle_a")["range"]
                        for _ in range(400)])
    truth = 40.0 - 2.25 - 5.5
    assert abs(r.mean() - truth) < 0.05 and 0.2 < r.std() < 0.3


def test_detection_probability_drops_detections():
    model, data = _model(_car("a", 40.0, 0.0))
    pose = EgoPose.from_body(model, data, "ego")
    spec = _front(clutter_rate=0.0, detection_probability=0.7)
    rng = np.random.default_rng(1)
    hits = sum(len(radar_detections(model, data, spec, pose, rng)) for _ in range(500))
    assert 0.63 * 500 < hits < 0.77 * 500


def test_clutter_is_stationary_ground_inside_the_beams():
    model, data = _model("")
    _set_velocity(model, data, "ego", linear=(8.0, 0, 0))
    pose = EgoPose.from_body(model, data, "ego")
    spec = _front(clutter_rate=6.0, velocity_noise=0.0)
    rng = np.random.default_rng(5)
    scans = [radar_detections(model, data, spec, pose, rng) for _ in range(300)]
    counts = np.array([len(s) for s in scans])
    assert abs(counts.mean() - 6.0) < 0.5
    allc = np.concatenate(scans)
    assert np.all(allc["clutter"]) and np.all(allc["body"] == -1)
    long_ok = (allc["range"] <= 160.0) & (np.abs(allc["azimuth"]) <= math.radians(10.0) + 1e-6)
    near_ok = (allc["range"] <= 70.0) & (np.abs(allc["azimuth"]) <= math.radians(45.0) + 1e-6)
    assert np.all(long_ok | near_ok)
    assert np.allclose(allc["radial_velocity"], -8.0 * np.cos(allc["azimuth"]), atol=1e-4)


@pytest.mark.parametrize("bad", [{"max_range": 0.0}, {"half_fov_deg": -1.0}, {"near_range": 200.0},
                                 {"near_range": 50.0, "near_half_fov_deg": 0.0}, {"detection_probability": 1.5},
                                 {"range_noise": -0.1}, {"clutter_rate": math.inf}, {"position": (1, 2)},
                                 {"min_range": 200.0}, {"half_fov_deg": 120.0}])
def test_radar_spec_rejects_bad_values(bad):
    with pytest.raises(ValueError):
        _front(**bad)


def test_bad_arguments_raise():
    model, data = _model("")
    pose = EgoPose.from_body(model, data, "ego")
    with pytest.raises(ValueError, match="Generator"):
        radar_detections(model, data, _front(), pose, np.random.RandomState(0))
    with pytest.raises(ValueError, match="rotation"):
        EgoPose(position=np.zeros(3), rotation=np.eye(2), linear_velocity=np.zeros(3), angular_velocity=np.zeros(3))
    with pytest.raises(ValueError, match="nobody"):
        EgoPose.from_body(model, data, "nobody")


# ------------------------------------------------------------------------------------ MJCF, observables
def test_attach_radars_and_fixed_size_observable():
    root = mjcf.from_xml_string(f"""<mujoco><worldbody><geom name="road_surface" type="plane" size="0 0 1"/>
      <body name="ego"><freejoint/><geom name="ego_hull" type="box" pos="2 0 1.6" size="3.5 1.1 1.3"
      group="{GROUP_EGO}"/></body>{_car("a", 30.0, 1.0)}</worldbody></mujoco>""")
    sites = attach_radars(root.find("body", "ego"), default_radar_rig())
    assert [s.name for s in sites] == ["radar_front", "radar_rear"]
    physics = mjcf.Physics.from_mjcf_model(root)
    physics.forward()
    m = physics.model.ptr
    site = m.site("radar_front").id
    assert np.allclose(physics.data.site_xpos[site], default_radar_rig()[0].position)
    obs = radar_observables(default_radar_rig(), "ego", np.random.default_rng(0), max_detections=16)
    arr = obs["radar_front"].observation_callable(physics)()
    assert arr.shape == (16, len(OBSERVATION_FIELDS)) and arr.dtype == np.float32
    valid = arr[arr[:, 0] == 1.0]
    assert len(valid) >= 1
    assert np.all(np.diff(valid[:, 1]) >= 0)  # nearest first
    car = valid[np.argmin(np.abs(valid[:, 1] - (30.0 - 2.25 - 5.5)))]
    assert abs(car[1] - (30.0 - 2.25 - 5.5)) < 0.5
    empty = detections_to_array(np.zeros(0, DETECTION_DTYPE), 4)
    assert empty.shape == (4, len(OBSERVATION_FIELDS)) and not empty.any()
