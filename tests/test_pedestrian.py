"""The articulated pedestrian: model conventions, motions, physical tracking, ragdoll on impact, scripts."""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest
from dm_control import mjcf

from unicve_sim.behaviours.motions import (
    ACTUATED_JOINTS,
    LIMIT_HI,
    LIMIT_LO,
    Behaviour,
    BodyProportions,
    Motion,
    MotionParams,
    Style,
    pelvis_height,
)
from unicve_sim.behaviours.pedestrian_scripts import (
    BusStopHailer,
    BusView,
    Bystander,
    CrosswalkCrosser,
    SidewalkWalker,
)
from unicve_sim.constants import (
    CONTROL_TIMESTEP,
    GROUP_EGO,
    GROUP_PEDESTRIAN,
    N_SUBSTEPS,
    Semantic,
    semantic_of_geom_name,
)
from unicve_sim.entities.flat_ground import FlatGround
from unicve_sim.entities.pedestrian import Pedestrian, PedestrianGroup
from unicve_sim.metrics import CollisionTracker, build_actor_table, ego_contacts
from unicve_sim.skeleton import JOINT_INDEX, NUM_JOINTS, bone_lengths


def _scene(n: int = 1, seed: int = 0, bus: bool = False):
    """Flat ground, ``n`` pedestrians and optionally a 6 t bus box on a slide joint (x) at y = 0."""
    rng = np.random.default_rng(seed)
    arena = FlatGround()
    if bus:
        body = arena.mjcf_model.worldbody.add("body", name="ego_bus", pos=(0, 0, 0))
        body.add("joint", name="ego_drive", type="slide", axis=(1, 0, 0))
        body.add(
            "geom",
            name="ego_box",
            type="box",
            size=(3.5, 1.1, 1.3),
            pos=(2.0, 0, 1.6),
            mass=6000,
            group=GROUP_EGO,
        )
        arena.mjcf_model.actuator.add(
            "velocity", name="ego_speed", joint="ego_drive", kv=24000, ctrlrange=(-1, 30), ctrllimited=True
        )
    peds = [Pedestrian(name=f"pedestrian_{k}", rng=rng) for k in range(n)]
    for p in peds:
        arena.attach(p)
    physics = mjcf.Physics.from_mjcf_model(arena.mjcf_model)
    for p in peds:
        p.after_compile(physics, None)
    return physics, peds


def _step(physics, peds, steps: int) -> None:
    for _ in range(steps):
        for p in peds:
            p.update(physics, float(physics.data.time))
        physics.step()


# ------------------------------------------------------------------------------------------- body
def test_body_proportions_sample_in_range_and_validated():
    rng = np.random.default_rng(1)
    heights = [BodyProportions.sample(rng).height for _ in range(200)]
    assert 1.6 <= min(heights) and max(heights) <= 1.9
    b = BodyProportions.sample(rng)
    assert (
        abs(b.pelvis_height + b.torso_lower + b.torso_upper + b.neck + b.head + b.head_top - b.height) < 1e-9
    )
    with pytest.raises(ValueError, match="height"):
        BodyProportions.from_height(2.5)
    with pytest.raises(ValueError, match="height_range"):
        BodyProportions.sample(rng, height_range=(1.9, 1.6))
    with pytest.raises(ValueError, match="thigh"):
        BodyProportions(thigh=-0.4)


def test_model_conventions_geoms_groups_semantics_and_sites():
    physics, (ped,) = _scene()
    m = physics.model
    gids = ped.geom_ids(physics, visual=True)
    assert 10 <= len(ped.geom_ids(physics)) <= 20
    for g in gids:
        name = m.id2name(g, "geom")
        assert name.split("/")[-1].startswith("pedestrian_"), name
        assert m.geom_group[g] == GROUP_PEDESTRIAN
        assert semantic_of_geom_name(name) == Semantic.PEDESTRIAN
    assert set(m.geom_type[ped.geom_ids(physics)]) <= {2, 3}  # spheres and capsules only
    assert len(ped.joint_sites) == NUM_JOINTS
    # the metrics see the pedestrian as one actor of class PEDESTRIAN
    table = build_actor_table(physics)
    actors = {table.actor_of_geom[g] for g in ped.geom_ids(physics)}
    assert len(actors) == 1 and table.actor_semantic[actors.pop()] == Semantic.PEDESTRIAN
    # finite, human mass: no mocap body anywhere
    assert m.nmocap == 0
    assert 45.0 < ped.mass < 110.0
    # 25 position servos, one per actuated hinge, limits matching the motion library
    assert m.nu == len(ACTUATED_JOINTS) == 25
    np.testing.assert_allclose(m.actuator_ctrlrange[:, 0], LIMIT_LO)
    np.testing.assert_allclose(m.actuator_ctrlrange[:, 1], LIMIT_HI)


def test_pedestrians_touch_the_ground_and_bus_but_not_each_other():
    physics, (a, b) = _scene(2)
    m = physics.model
    ga, gb = a.geom_ids(physics), b.geom_ids(physics)

    def collide(g1, g2):
        return bool(
            (m.geom_contype[g1] & m.geom_conaffinity[g2]) or (m.geom_contype[g2] & m.geom_conaffinity[g1])
        )

    ground = m.name2id("road_ground", "geom")
    assert all(collide(g, ground) for g in ga)
    assert not any(collide(g1, g2) for g1 in ga for g2 in gb)
    assert not any(collide(g1, g2) for g1 in ga for g2 in ga)


# ----------------------------------------------------------------------------------------- motions
@pytest.mark.parametrize("behaviour", list(Behaviour))
def test_motions_are_deterministic_within_limits_and_grounded(behaviour):
    body = BodyProportions.from_height(1.72)
    params = MotionParams.sample(behaviour, np.random.default_rng(int(behaviour)), style=Style())
    t = np.linspace(0.0, 6.0, 301)
    a = Motion(behaviour, params).pose(t, body)
    b = Motion(behaviour, params).pose(t, body)
    np.testing.assert_array_equal(a.joints, b.joints)
    assert a.joints.shape == (301, 25)
    assert np.all(a.joints >= LIMIT_LO) and np.all(a.joints <= LIMIT_HI)
    assert np.all(
        (a.pelvis_height > 0.75 * body.pelvis_height) & (a.pelvis_height < 1.1 * body.pelvis_height)
    )
    moving = behaviour in (Behaviour.WALK, Behaviour.CROSS_WALK, Behaviour.RUN_CROSS)
    assert (np.min(a.speed) > 0.5) == moving


@pytest.mark.parametrize("behaviour", [Behaviour.WALK, Behaviour.RUN_CROSS, Behaviour.STAND])
def test_lower_foot_touches_the_ground_in_mujoco(behaviour):
    """The analytic pelvis height agrees with MuJoCo's geometry: the lower sole is at the clearance."""
    physics, (ped,) = _scene(seed=3)
    motion = Motion(
        behaviour, MotionParams(speed=3.0 if behaviour == Behaviour.RUN_CROSS else 1.3, seed=2), ped.style
    )
    t = np.linspace(0.0, 3.0, 40)
    pose = motion.pose(t, ped.body)
    if behaviour == Behaviour.RUN_CROSS:  # the flight phase lifts the body on purpose: compare without it
        pose = dataclasses.replace(
            pose, pelvis_height=pelvis_height(pose.joints, pose.pelvis_rpy[..., 0], ped.body)
        )
    rows = ped.kinematic_qpos(physics, np.zeros((40, 2)), np.zeros(40), pose)
    m, d = physics.model.ptr, physics.data.ptr
    feet = [m.geom(f"pedestrian_0/pedestrian_foot_{s}").id for s in "lr"]
    lowest = []
    for row in rows:
        d.qpos[ped.qpos_indices(physics)] = row
        mujoco.mj_kinematics(m, d)
        z = []
        for g in feet:
            axis = d.geom_xmat[g].reshape(3, 3)[:, 2] * m.geom_size[g, 1]
            z += [
                d.geom_xpos[g, 2] + axis[2] - m.geom_size[g, 0],
                d.geom_xpos[g, 2] - axis[2] - m.geom_size[g, 0],
            ]
        lowest.append(min(z))
    lowest = np.array(lowest)
    assert np.all(lowest > -0.002) and np.all(lowest < 0.015), lowest


def test_motion_params_validate():
    with pytest.raises(ValueError, match="handedness"):
        MotionParams(handedness=0)
    with pytest.raises(ValueError, match="tempo"):
        MotionParams(tempo=-1.0)
    with pytest.raises(ValueError, match="behaviour"):
        Motion(42)
    with pytest.raises(ValueError, match="finite"):
        Motion(Behaviour.WALK).pose([0.0, float("nan")])


def test_confusable_pairs_differ_where_they_should():
    body = BodyProportions.from_height(1.75)
    t = np.linspace(1.0, 4.0, 61)
    style = Style()
    hail = Motion(Behaviour.WAVE_HAIL, MotionParams(handedness=1, seed=3), style).pose(t, body).joints
    yld = Motion(Behaviour.WAVE_YIELD, MotionParams(handedness=1, seed=3), style).pose(t, body).joints
    stand = Motion(Behaviour.STAND, MotionParams(seed=3), style).pose(t, body).joints
    phone = Motion(Behaviour.PHONE, MotionParams(handedness=1, seed=3), style).pose(t, body).joints
    j = {n: i for i, n in enumerate(ACTUATED_JOINTS)}
    # hail: arm overhead, oscillating sideways (abduction); yield: arm forward, oscillating up-down (flexion)
    assert hail[:, j["shoulder_flex_r"]].mean() > 2.0 > yld[:, j["shoulder_flex_r"]].mean() > 1.0
    assert np.ptp(hail[:, j["shoulder_abd_r"]]) > 2 * np.ptp(yld[:, j["shoulder_abd_r"]])
    assert np.ptp(yld[:, j["shoulder_flex_r"]]) > 2 * np.ptp(hail[:, j["shoulder_flex_r"]])
    # stand vs phone: the right arm and the head differ, the legs and left arm do not
    legs_and_left = [
        j[n] for n in ACTUATED_JOINTS if n.startswith(("hip", "knee", "ankle")) or n.endswith("_l")
    ]
    np.testing.assert_allclose(stand[:, legs_and_left], phone[:, legs_and_left], atol=1e-9)
    assert phone[:, j["elbow_r"]].mean() > stand[:, j["elbow_r"]].mean() + 1.0


# ------------------------------------------------------------------------------------------ physics
def test_scripted_body_tracks_its_motion_and_skeleton_is_rigid():
    physics, (ped,) = _scene(seed=4)
    ped.set_motion(Motion(Behaviour.WALK, MotionParams(speed=1.4, seed=1), ped.style), 0.0, blend=0.0)
    ped.place(physics, (0.0, 0.0), 0.3)
    joints, errors = [], []
    for k in range(600):  # 3 s
        _step(physics, [ped], 1)
        if k % 10 == 0:
            joints.append(ped.joint_positions(physics))
            errors.append(np.linalg.norm(ped.pelvis_pose(physics)[:2] - ped.position()))
    joints = np.array(joints)
    bl = bone_lengths(joints)
    assert np.max(bl.max(0) - bl.min(0)) < 1e-3  # bones are rigid bodies: constant within 1 mm
    assert max(errors[5:]) < 0.06  # pelvis within a few cm of the scripted root (sway included)
    travelled = ped.pelvis_pose(physics)[:2] - 0.0
    assert 3.0 < np.linalg.norm(travelled) < 5.0  # ~1.4 m/s for 3 s
    heading = math.atan2(travelled[1], travelled[0])
    assert abs(heading - 0.3) < 0.1
    # it walks: the feet are near the ground, the head near the body's height
    z = joints[:, :, 2]
    assert z[:, JOINT_INDEX["foot_left"]].min() < 0.08
    assert abs(z[:, JOINT_INDEX["head"]].mean() - 0.92 * ped.body.height) < 0.08


def test_bus_hit_makes_one_ragdoll_and_one_pedestrian_collision():
    physics, (ped, bystander) = _scene(2, seed=2, bus=True)
    for p, xy in ((ped, (12.0, 0.3)), (bystander, (12.0, 6.0))):
        p.set_motion(Motion(Behaviour.STAND, MotionParams(seed=0), p.style), 0.0, blend=0.0)
        p.place(physics, xy, math.pi / 2)
    bus_geom = np.array([physics.model.name2id("ego_box", "geom")])
    for p in (ped, bystander):
        p.watch_impacts(bus_geom)
    drive = physics.model.jnt_qposadr[physics.model.name2id("ego_drive", "joint")]
    physics.data.qvel[drive] = 8.0
    physics.data.ctrl[physics.model.name2id("ego_speed", "actuator")] = 8.0
    table = build_actor_table(physics)
    tracker = CollisionTracker.from_table(table)
    assert not ped.is_ragdoll(physics)
    pelvis_z0 = ped.pelvis_height(physics)
    lowest, hit_time, speed_after = pelvis_z0, None, None
    for _ in range(int(2.0 / CONTROL_TIMESTEP) * N_SUBSTEPS):
        _step(physics, [ped, bystander], 1)
        touching = ego_contacts(physics, table.ego_geom_ids, table.actor_of_geom)
        if touching:
            tracker.update(float(physics.data.time), touching)
        if ped.is_ragdoll(physics) and hit_time is None:
            hit_time = float(physics.data.time)
        if hit_time is not None and speed_after is None and physics.data.time > hit_time + 0.2:
            speed_after = float(physics.data.qvel[drive])
        lowest = min(lowest, ped.pelvis_height(physics))
    assert ped.is_ragdoll(physics) and not bystander.is_ragdoll(physics)
    # the front of the bus (x = 5.5 + 8 t) reaches the body (x ~ 11.8) after ~0.8 s
    assert hit_time is not None and 0.7 < hit_time < 0.9
    hits = [c for c in tracker.infractions if table.actor_semantic[c.actor_id] == Semantic.PEDESTRIAN]
    assert len(hits) == 1 and hits[0].actor_name == "pedestrian_0"
    assert lowest < 0.6 * pelvis_z0  # knocked down
    assert np.linalg.norm(ped.pelvis_pose(physics)[:2] - (12.0, 0.3)) > 3.0  # thrown ahead of the bus
    assert abs(bystander.pelvis_pose(physics)[0] - 12.0) < 0.1
    # the 6 t bus barely notices the impact of a 50-100 kg body (finite mass, no mocap shove)
    assert speed_after is not None and speed_after > 7.5
    # restore undoes the release for the next episode
    ped.initialize_episode(physics, None)
    assert not ped.is_ragdoll(physics)


def test_actor_source_reads_poses_from_mujoco():
    physics, peds = _scene(3, seed=5)
    for i, p in enumerate(peds):
        p.place(physics, (2.0 * i, -1.0), 0.5 * i)
    pose, vel, size = PedestrianGroup(peds).read(physics)
    np.testing.assert_allclose(pose[:, :2], [[0, -1], [2, -1], [4, -1]], atol=0.05)
    np.testing.assert_allclose(pose[:, 2], [0.0, 0.5, 1.0], atol=0.1)
    assert vel.shape == (3, 2) and np.all(size > 0)
    with pytest.raises(ValueError, match="unique"):
        PedestrianGroup([peds[0], peds[0]])


def test_place_validates():
    physics, (ped,) = _scene()
    with pytest.raises(ValueError, match="xy"):
        ped.place(physics, (0.0, float("nan")), 0.0)
    with pytest.raises(ValueError, match="heading"):
        ped.set_heading(float("inf"))
    with pytest.raises(ValueError, match="Motion"):
        ped.set_motion("walk", 0.0)


# ------------------------------------------------------------------------------------------ scripts
def _bus(x: float, speed: float, y: float = 0.0) -> BusView:
    return BusView(position=np.array([x, y]), heading=0.0, velocity=np.array([speed, 0.0]), speed=speed)


def _drive(script, physics, peds, bus_fn, seconds: float) -> list[str]:
    """Step a script at 10 Hz against a scripted bus; returns the states it went through."""
    states = []
    for k in range(int(seconds / CONTROL_TIMESTEP)):
        t = k * CONTROL_TIMESTEP
        script.step(physics, float(physics.data.time), bus_fn(t))
        _step(physics, peds, N_SUBSTEPS)
        if not states or states[-1] != script.state:
            states.append(script.state)
    return states


def test_crosser_waves_until_the_bus_stops_then_crosses():
    physics, (ped,) = _scene(seed=6)
    script = CrosswalkCrosser(
        ped, np.random.default_rng(0), start=(20.0, -4.0), kerb=(20.0, -4.0), far_side=(20.0, 4.0)
    )
    script.reset(physics, 0.0)

    def bus(t):  # approaches at 8 m/s, brakes at 2 m/s^2 to stop 6 m before the crosswalk
        v0, a = 8.0, 2.0
        t_stop = v0 / a
        x_stop = 20.0 - 5.5 - 6.0
        start = x_stop - v0 * t_stop / 2
        if t < 3.0:
            return _bus(start - v0 * (3.0 - t), v0)
        tb = min(t - 3.0, t_stop)
        return _bus(start + v0 * tb - a * tb * tb / 2, max(v0 - a * tb, 0.0))

    states = _drive(script, physics, [ped], bus, 14.0)
    assert states[:2] == ["waiting", "waving"]
    assert "crossing" in states and states[-1] == "crossed"
    assert ped.position()[1] > 3.5


def test_crosser_steps_back_when_the_bus_does_not_yield():
    physics, (ped,) = _scene(seed=7)
    script = CrosswalkCrosser(
        ped,
        np.random.default_rng(1),
        start=(30.0, -4.0),
        kerb=(30.0, -4.0),
        far_side=(30.0, 4.0),
        safe_gap_s=(6.0, 6.0),
    )
    script.reset(physics, 0.0)

    # a slow bus 40 m away (20 s: safe), then it accelerates to 14 m/s while the pedestrian is on the road
    def bus(t):
        x0 = 30.0 - 5.5 - 40.0
        return _bus(x0 + 2.0 * t, 2.0) if t < 0.6 else _bus(x0 + 1.2 + 14.0 * (t - 0.6), 14.0)

    states, y_when_bus_passes = [], []
    for k in range(50):
        t = k * CONTROL_TIMESTEP
        view = bus(t)
        script.step(physics, float(physics.data.time), view)
        _step(physics, [ped], N_SUBSTEPS)
        if not states or states[-1] != script.state:
            states.append(script.state)
        if abs(view.gap_ahead(np.array([30.0, 0.0]))) < 2.0:  # bus front at the crosswalk
            y_when_bus_passes.append(ped.pelvis_pose(physics)[1])
    assert states[:4] == ["crossing", "stepping_back", "waiting", "waving"], states
    assert y_when_bus_passes and max(y_when_bus_passes) < -3.2  # back on the kerb, off the bus's path
    assert states[-1] == "crossing"  # once the bus has gone past


def test_hailer_hails_the_approaching_bus_and_walks_to_the_door():
    physics, (ped,) = _scene(seed=8)
    script = BusStopHailer(
        ped,
        np.random.default_rng(2),
        stop_position=(40.0, -4.5),
        road_heading=0.0,
        hail_distance=(30.0, 30.0),
    )

    def bus(t):  # approaches at 8 m/s and stops with its front 2 m past the passenger
        x_stop = 40.0 + 2.0 - 5.5
        return _bus(min(x_stop, x_stop - 40.0 + 8.0 * t), 0.0 if t >= 5.0 else 8.0, y=-1.75)

    script.reset(physics, 0.0)
    states = _drive(script, physics, [ped], bus, 12.0)
    assert states[0] == "waiting" and "hailing" in states and "boarding" in states
    assert states[-1] == "at_door"


def test_walker_and_bystander_keep_to_their_places():
    physics, (w, b) = _scene(2, seed=9)
    walker = SidewalkWalker(w, np.random.default_rng(3), [(0.0, 5.0), (6.0, 5.0)], pause_probability=0.0)
    stander = Bystander(b, np.random.default_rng(4), position=(3.0, -5.0), heading=0.0, dwell_s=(1.0, 2.0))
    walker.reset(physics, 0.0)
    stander.reset(physics, 0.0)
    far = BusView.far_away()
    xs = []
    behaviours = set()
    for k in range(120):
        for s in (walker, stander):
            s.step(physics, float(physics.data.time), far)
        behaviours.add(b.behaviour)
        _step(physics, [w, b], N_SUBSTEPS)
        xs.append(w.position()[0])
    assert max(xs) > 5.0 and min(xs[40:]) < 3.0  # reached the far end and came back
    assert np.all(np.abs(np.array([w.position()[1]]) - 5.0) < 0.5)
    assert np.linalg.norm(b.pelvis_pose(physics)[:2] - (3.0, -5.0)) < 0.2
    assert len(behaviours) >= 2


def test_scripts_validate_their_inputs():
    physics, (ped,) = _scene()
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="far_side"):
        CrosswalkCrosser(ped, rng, start=(0, 0), kerb=(0, 0), far_side=(0, 0.5))
    with pytest.raises(ValueError, match="waypoints"):
        SidewalkWalker(ped, rng, [(0.0, 0.0)])
    with pytest.raises(ValueError, match="rng"):
        Bystander(ped, 42, position=(0, 0), heading=0.0)
    with pytest.raises(ValueError, match="BusView"):
        BusView(position=np.array([0.0, np.nan]), heading=0.0, velocity=np.zeros(2), speed=0.0)


def test_six_pedestrian_scene_hits_exactly_one(full):
    from bench.bench_pedestrians import build_scene, run

    scene = build_scene(seed=0)
    result = run(scene, 20.0 if full else 10.0)
    hits = [c for c in scene.collisions() if scene.table.actor_semantic[c.actor_id] == Semantic.PEDESTRIAN]
    assert [c.actor_name for c in hits] == ["pedestrian_2"]
    assert [p.name for p in scene.pedestrians if p.is_ragdoll(scene.physics)] == ["pedestrian_2"]
    visited = {s for row in result["states"] for s in row}
    assert {"hailing", "waving", "crossing", "walking"} <= visited


def test_composer_hooks_play_the_motion_and_reset_between_episodes():
    from dm_control import composer

    class _Task(composer.Task):
        def __init__(self):
            self._arena = FlatGround()
            self.ped = Pedestrian(name="pedestrian_0", rng=np.random.default_rng(0))
            self._arena.attach(self.ped)
            self.set_timesteps(control_timestep=CONTROL_TIMESTEP, physics_timestep=0.005)

        @property
        def root_entity(self):
            return self._arena

        def initialize_episode(self, physics, random_state):
            self.ped.set_motion(
                Motion(Behaviour.WALK, MotionParams(speed=1.2, seed=0), self.ped.style), 0.0, 0.0
            )
            self.ped.place(physics, (1.0, 2.0), 0.0, time=0.0)

        def get_reward(self, physics):
            return 0.0

    task = _Task()
    env = composer.Environment(task, random_state=0)
    for episode in range(2):
        env.reset()
        physics = env.physics
        assert not task.ped.is_ragdoll(physics)
        np.testing.assert_allclose(task.ped.pelvis_pose(physics)[:2], (1.0, 2.0), atol=0.05)
        for _ in range(10):  # 1 s: before_substep plays the walk
            env.step(np.zeros(env.action_spec().shape))
        x, y, _ = task.ped.pelvis_pose(physics)
        assert 1.9 < x < 2.5 and abs(y - 2.0) < 0.1
        task.ped.release(physics)  # the next reset must undo this
