"""Pedestrian benchmark: a bus-sized box driving past six scripted pedestrians, physics only.

The scene: a straight two-lane road along x (right-hand traffic; kerbs at y = +-3.5 m), a 7.0 x 2.2 x
2.9 m, 6 t box on a slide joint driven at 8 m/s by a velocity servo (the bus, geoms ``ego_*`` in group
2), and six pedestrians running every script: a passenger at a bus stop (hails, sees the bus pass),
an attentive crosser (waits and waves the bus to yield, crosses after it), an inattentive crosser
who steps out in front of the bus (is hit, becomes a ragdoll, the bus brakes), two sidewalk walkers
and a bystander. The collision is counted by the metrics' own contact reader and tracker.

Reported: real-time factor on one core (MuJoCo steps + pedestrian updates + scripts at 10 Hz; no
sensors, no rendering), MuJoCo cost per pedestrian per physics step (scene minus the bus-only scene),
the Python cost of a pedestrian update per step, and the collision count.

    .venv/bin/python -m bench.bench_pedestrians --json out/bench/pedestrians.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from typing import Any

import mujoco
import numpy as np
from dm_control import mjcf

from unicve_sim.behaviours.pedestrian_scripts import (
    BusStopHailer,
    BusView,
    Bystander,
    CrosswalkCrosser,
    PedestrianScript,
    SidewalkWalker,
)
from unicve_sim.constants import CONTROL_TIMESTEP, GROUP_EGO, N_SUBSTEPS, Semantic
from unicve_sim.entities.flat_ground import FlatGround
from unicve_sim.entities.pedestrian import Pedestrian
from unicve_sim.metrics import CollisionTracker, build_actor_table, ego_contacts

BUS_SIZE = (7.0, 2.2, 2.9)
BUS_REAR_OVERHANG = 1.5  # rear axle to the rear face
BUS_CLEARANCE = 0.3
BUS_MASS = 6000.0
BUS_LANE_Y = -1.75
BUS_START_X = -40.0
BUS_SPEED = 8.0
BUS_BRAKE = 6.0  # m/s^2 once it has hit someone
CROSSWALK_X = 22.0


@dataclasses.dataclass
class PedestrianScene:
    """A compiled bus-and-pedestrians scene with its scripts and collision bookkeeping."""

    physics: Any
    pedestrians: list[Pedestrian]
    scripts: list[PedestrianScript]
    bus_joint: int
    bus_actuator: int
    bus_geoms: np.ndarray
    hit_index: int  # the pedestrian scripted to step out in front of the bus
    table: Any
    tracker: CollisionTracker
    target_speed: float = BUS_SPEED
    braking: bool = False

    def bus_view(self) -> BusView:
        d = self.physics.data
        x = float(d.qpos[self.bus_joint])
        v = float(d.qvel[self.bus_joint])
        return BusView(
            position=np.array([x, BUS_LANE_Y]),
            heading=0.0,
            velocity=np.array([v, 0.0]),
            speed=v,
            front_offset=BUS_SIZE[0] - BUS_REAR_OVERHANG,
        )

    def collisions(self) -> list[Any]:
        return list(self.tracker.infractions)


def _bus(arena: FlatGround) -> None:
    root = arena.mjcf_model
    length, width, height = BUS_SIZE
    body = root.worldbody.add("body", name="ego_bus", pos=(0.0, BUS_LANE_Y, 0.0))
    body.add("joint", name="ego_drive", type="slide", axis=(1, 0, 0), damping=0.0)
    centre = (0.5 * length - BUS_REAR_OVERHANG, 0.0, BUS_CLEARANCE + 0.5 * (height - BUS_CLEARANCE))
    body.add(
        "geom",
        name="ego_box",
        type="box",
        size=(0.5 * length, 0.5 * width, 0.5 * (height - BUS_CLEARANCE)),
        pos=centre,
        mass=BUS_MASS,
        group=GROUP_EGO,
        rgba=(0.93, 0.93, 0.88, 1),
    )
    root.actuator.add(
        "velocity",
        name="ego_speed",
        joint="ego_drive",
        kv=BUS_MASS * 4.0,
        ctrlrange=(-1, 30),
        ctrllimited=True,
        forcelimited=True,
        forcerange=(-BUS_MASS * 7, BUS_MASS * 3),
    )


def build_scene(seed: int = 0, pedestrians: bool = True) -> PedestrianScene:
    """The benchmark scene (six pedestrians, or the bus alone for the baseline cost)."""
    rng = np.random.default_rng(seed)
    arena = FlatGround()
    _bus(arena)
    peds: list[Pedestrian] = []
    if pedestrians:
        peds = [Pedestrian(name=f"pedestrian_{k}", rng=rng) for k in range(6)]
        for p in peds:
            arena.attach(p)
    physics = mjcf.Physics.from_mjcf_model(arena.mjcf_model)
    for p in peds:
        p.after_compile(physics, None)
    m = physics.model
    bus_joint = int(m.jnt_qposadr[m.name2id("ego_drive", "joint")])
    bus_geoms = np.array([m.name2id("ego_box", "geom")])
    bus_actuator = int(m.name2id("ego_speed", "actuator"))
    table = build_actor_table(physics)
    tracker = CollisionTracker.from_table(table)
    scripts: list[PedestrianScript] = []
    if pedestrians:
        t_front = (CROSSWALK_X - (BUS_SIZE[0] - BUS_REAR_OVERHANG) - BUS_START_X) / BUS_SPEED
        cross_speed = 1.3
        wait = t_front - (abs(-4.0 - BUS_LANE_Y) / cross_speed) - 0.2
        scripts = [
            BusStopHailer(
                peds[0], np.random.default_rng([seed, 0]), stop_position=(12.0, -4.6), road_heading=0.0
            ),
            CrosswalkCrosser(
                peds[1],
                np.random.default_rng([seed, 1]),
                start=(30.0, 9.0),
                kerb=(30.0, 4.0),
                far_side=(30.0, -4.5),
            ),
            CrosswalkCrosser(
                peds[2],
                np.random.default_rng([seed, 2]),
                start=(CROSSWALK_X, -4.0),
                kerb=(CROSSWALK_X, -4.0),
                far_side=(CROSSWALK_X, 4.5),
                attentive=False,
                wait_s=wait,
                crossing_speed=cross_speed,
            ),
            SidewalkWalker(peds[3], np.random.default_rng([seed, 3]), [(0.0, 5.5), (25.0, 5.5), (50.0, 5.5)]),
            SidewalkWalker(
                peds[4], np.random.default_rng([seed, 4]), [(55.0, -5.6), (35.0, -5.6), (5.0, -5.8)]
            ),
            Bystander(peds[5], np.random.default_rng([seed, 5]), position=(40.0, -5.0), heading=math.pi / 2),
        ]
    scene = PedestrianScene(
        physics=physics,
        pedestrians=peds,
        scripts=scripts,
        bus_joint=bus_joint,
        bus_actuator=bus_actuator,
        bus_geoms=bus_geoms,
        hit_index=2,
        table=table,
        tracker=tracker,
    )
    reset(scene)
    return scene


def reset(scene: PedestrianScene) -> None:
    physics = scene.physics
    physics.reset()
    for p in scene.pedestrians:
        p.initialize_episode(physics, None)
    physics.data.qpos[scene.bus_joint] = BUS_START_X
    physics.data.qvel[scene.bus_joint] = BUS_SPEED
    scene.target_speed, scene.braking = BUS_SPEED, False
    for s in scene.scripts:
        s.reset(physics, 0.0)
    for p in scene.pedestrians:
        p.watch_impacts(scene.bus_geoms)
    physics.forward()


def control_step(
    scene: PedestrianScene, timers: dict[str, float] | None = None, metrics: bool = True
) -> None:
    """One 0.1 s control step: scripts, then 20 physics substeps (pedestrian updates, mj_step, metrics)."""
    physics = scene.physics
    m, d = physics.model.ptr, physics.data.ptr
    clock = time.perf_counter
    t0 = clock()
    bus = scene.bus_view()
    for s in scene.scripts:
        s.step(physics, float(d.time), bus)
    if scene.braking:
        scene.target_speed = max(0.0, scene.target_speed - BUS_BRAKE * CONTROL_TIMESTEP)
    d.ctrl[scene.bus_actuator] = scene.target_speed
    t1 = clock()
    t_peds = t_phys = t_metrics = 0.0
    ego = scene.table.ego_geom_ids
    for _ in range(N_SUBSTEPS):
        a = clock()
        now = float(d.time)
        for p in scene.pedestrians:
            p.update(physics, now)
        b = clock()
        mujoco.mj_step(m, d)
        c = clock()
        if metrics:
            touching = ego_contacts((m, d), ego, scene.table.actor_of_geom)
            if touching:
                scene.tracker.update(float(d.time), touching)
                scene.braking = True
        t_peds += b - a
        t_phys += c - b
        t_metrics += clock() - c
    if timers is not None:
        timers["scripts"] = timers.get("scripts", 0.0) + (t1 - t0)
        timers["pedestrians"] = timers.get("pedestrians", 0.0) + t_peds
        timers["mujoco"] = timers.get("mujoco", 0.0) + t_phys
        timers["metrics"] = timers.get("metrics", 0.0) + t_metrics


def run(scene: PedestrianScene, seconds: float, metrics: bool = True) -> dict[str, Any]:
    """Run ``seconds`` of simulated time; timings (s) by part, script states, collisions."""
    steps = int(round(seconds / CONTROL_TIMESTEP))
    timers: dict[str, float] = {}
    states: list[list[str]] = []
    for _ in range(steps):
        control_step(scene, timers, metrics)
        states.append([s.state for s in scene.scripts])
    sim = steps * CONTROL_TIMESTEP
    physics_only = timers["mujoco"] + timers["pedestrians"] + timers["scripts"]
    return {
        "sim_s": sim,
        "timers_s": timers,
        "rtf_physics_only": sim / physics_only,
        "rtf_with_metrics": sim / (physics_only + timers["metrics"]),
        "states": states,
        "physics_steps": steps * N_SUBSTEPS,
    }


def measure(seconds: float = 20.0, seed: int = 0, repeats: int = 3) -> dict[str, Any]:
    """Best-of-``repeats`` timings of the six-pedestrian scene and of the bus alone."""
    scene = build_scene(seed)
    best: dict[str, Any] | None = None
    for _ in range(repeats):
        reset(scene)
        scene.tracker = CollisionTracker.from_table(scene.table)
        r = run(scene, seconds)
        if best is None or r["rtf_physics_only"] > best["rtf_physics_only"]:
            best = r
    assert best is not None
    bus_only = build_scene(seed, pedestrians=False)
    base = None
    for _ in range(repeats):
        reset(bus_only)
        r = run(bus_only, seconds, metrics=False)
        base = r if base is None or r["timers_s"]["mujoco"] < base["timers_s"]["mujoco"] else base
    assert base is not None
    steps = best["physics_steps"]
    n_ped = len(scene.pedestrians)
    mujoco_per_step = best["timers_s"]["mujoco"] / steps * 1e6
    base_per_step = base["timers_s"]["mujoco"] / steps * 1e6
    collisions = scene.collisions()
    ped_hits = [c for c in collisions if scene.table.actor_semantic[c.actor_id] == int(Semantic.PEDESTRIAN)]
    ragdolls = [p.name for p in scene.pedestrians if p.is_ragdoll(scene.physics)]
    final_states = best["states"][-1]
    visited = [sorted({row[i] for row in best["states"]}) for i in range(n_ped)]
    return {
        "sim_seconds": best["sim_s"],
        "physics_steps": steps,
        "rtf_physics_only": best["rtf_physics_only"],
        "rtf_with_metrics": best["rtf_with_metrics"],
        "mujoco_step_us": mujoco_per_step,
        "bus_only_step_us": base_per_step,
        "mujoco_us_per_pedestrian_step": (mujoco_per_step - base_per_step) / n_ped,
        "update_us_per_pedestrian_step": best["timers_s"]["pedestrians"] / steps / n_ped * 1e6,
        "scripts_us_per_control_step": best["timers_s"]["scripts"] / (steps / N_SUBSTEPS) * 1e6,
        "pedestrian_collisions": len(ped_hits),
        "collided_with": [c.actor_name for c in ped_hits],
        "ragdolls": ragdolls,
        "script_states_visited": {scene.pedestrians[i].name: visited[i] for i in range(n_ped)},
        "script_final_states": {scene.pedestrians[i].name: final_states[i] for i in range(n_ped)},
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--json", default=None, help="also write the results here")
    a = p.parse_args(argv)
    from bench.harness import machine_info, markdown_table, single_thread_env, target

    single_thread_env()
    res = measure(a.seconds, a.seed, a.repeats)
    rows = [
        target("real-time factor, 6 pedestrians + bus, physics only", res["rtf_physics_only"], ">=", 5.0),
        target(
            "MuJoCo cost per pedestrian per step", res["mujoco_us_per_pedestrian_step"], "<=", 30.0, " us"
        ),
        target("pedestrian collisions counted", float(res["pedestrian_collisions"]), ">=", 1.0),
    ]
    print(markdown_table(rows))
    print(markdown_table([{k: v for k, v in res.items() if not isinstance(v, (dict, list))}]))
    print("visited:", json.dumps(res["script_states_visited"]))
    if a.json:
        from unicve_sim.io import atomic_write_json

        atomic_write_json(
            a.json, {"machine": machine_info(), "config": vars(a), "results": res, "targets": rows}
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
