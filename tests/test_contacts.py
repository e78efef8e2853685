"""Ego contacts read from MuJoCo: actors grouped by top-level body, road never a collision."""

from __future__ import annotations

import time

import mujoco
import numpy as np
import pytest
from dm_control import mujoco as dm_mujoco

from unicve_sim.constants import GROUP_EGO, Semantic
from unicve_sim.metrics import CollisionTracker, InfractionType, build_actor_table, ego_contacts

# An ego box (group 2) held above a car box that rests on the road, a pedestrian of two geoms (one
# unnamed, in a child body), and a building and a kerb on the world body.
SCENE = f"""
<mujoco>
  <option timestep="0.005" integrator="implicitfast" cone="elliptic"/>
  <worldbody>
    <geom name="road_surface" type="plane" size="30 30 0.1"/>
    <geom name="marking_centre" type="box" pos="0 -3 0.001" size="10 0.1 0.001" contype="0" conaffinity="0"/>
    <geom name="building_a" type="box" pos="12 0 2" size="2 2 2"/>
    <geom name="kerb_north" type="box" pos="0 6 0.07" size="20 0.15 0.07"/>
    <body name="vehicle_0" pos="0 0 0.5">
      <freejoint/>
      <geom name="vehicle_0/chassis" type="box" size="1.0 0.6 0.5" mass="1000"/>
      <geom type="box" pos="0.6 0 0.55" size="0.3 0.3 0.05" mass="10"/>
    </body>
    <body name="ego_bus" pos="0 0 1.6">
      <freejoint/>
      <geom name="ego_box" type="box" size="0.4 0.4 0.4" group="{GROUP_EGO}" mass="500"/>
    </body>
    <body name="pedestrian_1" pos="6 0 1.0">
      <geom name="pedestrian_1/torso" type="capsule" size="0.2 0.3"/>
      <body name="pedestrian_1/leg" pos="0 0 -0.6">
        <geom type="capsule" size="0.1 0.3"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


@pytest.fixture()
def model_data():
    m = mujoco.MjModel.from_xml_string(SCENE)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    return m, d


def _gid(m, name):
    return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)


def test_actor_table_groups_by_top_level_body(model_data):
    m, _ = model_data
    tab = build_actor_table(m)
    assert set(tab.actor_names) == {"building_a", "kerb_north", "vehicle_0", "pedestrian_1"}
    sem = dict(zip(tab.actor_names, tab.actor_semantic.tolist()))
    assert sem == {
        "building_a": Semantic.BUILDING,
        "kerb_north": Semantic.SIDEWALK,
        "vehicle_0": Semantic.VEHICLE,
        "pedestrian_1": Semantic.PEDESTRIAN,
    }
    assert tab.actor_of_geom[_gid(m, "road_surface")] == -1
    assert tab.actor_of_geom[_gid(m, "marking_centre")] == -1
    assert tab.actor_of_geom[_gid(m, "ego_box")] == -1
    assert tab.ego_geom_ids.tolist() == [_gid(m, "ego_box")]
    # the unnamed roof geom joins its car, the unnamed leg joins its pedestrian (class from body name)
    car = tab.actor_id("vehicle_0")
    ped = tab.actor_id("pedestrian_1")
    car_geoms = np.flatnonzero(tab.actor_of_geom == car)
    ped_geoms = np.flatnonzero(tab.actor_of_geom == ped)
    assert len(car_geoms) == 2 and len(ped_geoms) == 2
    assert all(tab.semantic_of_geom[g] == Semantic.PEDESTRIAN for g in ped_geoms)


def test_ego_contacts_dropping_on_a_car(model_data):
    m, d = model_data
    tab = build_actor_table(m)
    car = tab.actor_id("vehicle_0")
    assert d.ncon > 0  # the car already rests on the road
    assert ego_contacts((m, d), tab.ego_geom_ids, tab.actor_of_geom) == set()  # ego still in the air
    tracker = CollisionTracker.from_table(tab)
    seen_at = None
    n_substeps = 20
    for k in range(30):  # 3 s at 10 Hz control, 5 ms physics
        for _ in range(n_substeps):
            mujoco.mj_step(m, d)
        touching = ego_contacts((m, d), tab.ego_geom_ids, tab.actor_of_geom)
        assert touching <= {car}  # the car touches the road too, but the road is never an actor
        if touching and seen_at is None:
            seen_at = k
        tracker.update(d.time, touching, d.qpos[7:9])
    assert seen_at is not None and seen_at <= 3  # 0.2 m fall takes ~0.2 s
    assert touching == {car}  # resting on the car at the end
    infs = tracker.infractions
    assert len(infs) == 1
    assert infs[0].type is InfractionType.COLLISION_VEHICLE and infs[0].actor_name == "vehicle_0"


def test_ego_on_road_only_and_against_pedestrian_and_building(model_data):
    m, d = model_data
    tab = build_actor_table(m)
    ego_q = m.jnt_qposadr[m.body_jntadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "ego_bus")]]

    def place(x, y, z):
        d.qpos[ego_q : ego_q + 3] = (x, y, z)
        d.qpos[ego_q + 3 : ego_q + 7] = (1, 0, 0, 0)
        mujoco.mj_forward(m, d)
        return ego_contacts((m, d), tab.ego_geom_ids, tab.actor_of_geom)

    assert place(3.0, -3.0, 0.399) == set()  # resting on road and over a marking: no actor
    assert d.ncon > 0 and _gid(m, "ego_box") in set(d.contact.geom1) | set(d.contact.geom2)
    assert place(6.5, 0.0, 0.9) == {tab.actor_id("pedestrian_1")}
    assert place(9.65, 0.0, 0.399) == {tab.actor_id("building_a")}
    assert place(0.0, 5.5, 0.399) == {tab.actor_id("kerb_north")}
    assert place(9.65, 0.0, 0.399) == {tab.actor_id("building_a")}
    # the dm_control Physics path reads the same contacts
    physics = dm_mujoco.Physics.from_xml_string(SCENE)
    physics.data.qpos[:] = d.qpos
    physics.forward()
    assert ego_contacts(physics, tab.ego_geom_ids, tab.actor_of_geom) == {tab.actor_id("building_a")}


def test_margin_contacts_are_not_touches(model_data):
    m, d = model_data
    tab = build_actor_table(m)
    m.geom_margin[_gid(m, "ego_box")] = 0.2
    ego_q = m.jnt_qposadr[m.body_jntadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "ego_bus")]]
    d.qpos[ego_q : ego_q + 3] = (9.5, 0.0, 1.0)  # 0.1 m short of the building's face at x = 10
    mujoco.mj_forward(m, d)
    assert ego_contacts((m, d), tab.ego_geom_ids, tab.actor_of_geom) == set()
    assert ego_contacts((m, d), tab.ego_geom_ids, tab.actor_of_geom, max_distance=0.15) == {
        tab.actor_id("building_a")
    }


def test_bad_inputs(model_data):
    m, d = model_data
    tab = build_actor_table(m)
    with pytest.raises(ValueError, match="actor_of_geom"):
        ego_contacts((m, d), tab.ego_geom_ids, tab.actor_of_geom[:-1])
    with pytest.raises(ValueError, match="ego_geom_ids"):
        ego_contacts((m, d), np.array([m.ngeom]), tab.actor_of_geom)
    with pytest.raises(ValueError, match="Physics"):
        ego_contacts(m, tab.ego_geom_ids, tab.actor_of_geom)


def test_ego_contacts_cost(model_data):
    """Vectorised read: well under a control step's budget even with many contacts."""
    m, d = model_data
    tab = build_actor_table(m)
    for _ in range(100):
        mujoco.mj_step(m, d)
    n = 2000
    t0 = time.perf_counter()
    for _ in range(n):
        ego_contacts((m, d), tab.ego_geom_ids, tab.actor_of_geom)
    per_call_us = (time.perf_counter() - t0) / n * 1e6
    assert per_call_us < 200.0, per_call_us
