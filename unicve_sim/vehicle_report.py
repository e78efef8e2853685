"""Standard manoeuvres on flat ground that say whether the simulated bus behaves like a bus.

Each manoeuvre drives the bus exactly as a task does (an action every 0.1 s, the bus's substep hook
before each 5 ms physics step) and reads the results back from MuJoCo. There is no randomness: the
same spec always gives the same numbers, bit for bit.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from dm_control import mjcf

from unicve_sim.constants import N_SUBSTEPS, PHYSICS_TIMESTEP
from unicve_sim.entities.flat_ground import FlatGround
from unicve_sim.entities.minibus import Minibus, MinibusSpec

#: Manoeuvre settings (seconds, m/s).
ACCEL_TARGET_SPEED = 10.0
TOP_SPEED_RUN_S = 30.0
BRAKE_START_SPEED = 10.0
BRAKE_MAX_S = 10.0
STOPPED_SPEED = 0.01
TURN_SPEED = 3.0
TURN_SETTLE_S = 8.0
TURN_FIT_S = 12.0
REST_S = 10.0


class FlatTrack:
    """One bus on a flat plane, driven at the control rate like a task would drive it."""

    def __init__(self, spec: MinibusSpec | None = None) -> None:
        self.arena = FlatGround()
        self.bus = Minibus(spec)
        self.arena.add_free_entity(self.bus)
        self.physics = mjcf.Physics.from_mjcf_model(self.arena.mjcf_model)

    def reset(self, x: float = 0.0, y: float = 0.0, yaw: float = 0.0, speed: float = 0.0) -> None:
        self.physics.reset()
        self.bus.initialize_episode(self.physics, None)
        self.bus.set_pose(self.physics, x, y, yaw, speed=speed)

    def control_step(self, action: Sequence[float], per_substep=None) -> None:
        """Apply ``action`` and run one control period; ``per_substep(physics)`` is called after each substep."""
        self.bus.apply_action(self.physics, action)
        for _ in range(N_SUBSTEPS):
            self.bus.before_substep(self.physics)
            self.physics.step()
            if per_substep is not None:
                per_substep(self.physics)

    @property
    def time(self) -> float:
        return float(self.physics.data.time)


def _n_control_steps(seconds: float) -> int:
    return round(seconds / (N_SUBSTEPS * PHYSICS_TIMESTEP))


def acceleration_test(track: FlatTrack) -> dict[str, float]:
    """Full throttle from rest: time to 10 m/s and the highest speed reached (the governor's limit)."""
    track.reset()
    bus = track.bus
    reached: list[float] = []
    top = [0.0]

    def record(ph) -> None:
        v = bus.forward_speed(ph)
        top[0] = max(top[0], v)
        if not reached and v >= ACCEL_TARGET_SPEED:
            reached.append(float(ph.data.time))

    for _ in range(_n_control_steps(TOP_SPEED_RUN_S)):
        track.control_step([1.0, 0.0, 0.0], record)
    return {"accel_0_10_s": reached[0] if reached else math.inf, "top_speed_mps": top[0]}


def braking_test(track: FlatTrack) -> dict[str, float]:
    """Full brake from 10 m/s straight ahead: stopping distance, mean deceleration and time to stop."""
    track.reset(speed=BRAKE_START_SPEED)
    bus, physics = track.bus, track.physics
    start = bus.pose(physics)[:2].copy()
    stop_time: list[float] = []

    def record(ph) -> None:
        if not stop_time and bus.forward_speed(ph) <= STOPPED_SPEED:
            stop_time.append(float(ph.data.time))

    for _ in range(_n_control_steps(BRAKE_MAX_S)):
        track.control_step([0.0, 1.0, 0.0], record)
        if stop_time:
            break
    if not stop_time:
        raise RuntimeError(f"the bus did not stop within {BRAKE_MAX_S} s of full braking from "
                           f"{BRAKE_START_SPEED} m/s (speed now {bus.forward_speed(physics):.3f} m/s)")
    distance = float(np.linalg.norm(bus.pose(physics)[:2] - start))
    # Distance-averaged deceleration v0^2 / (2 d): the last few cm/s die away softly (MuJoCo's brake
    # friction is a soft constraint), which would inflate a stop-time based mean but not the distance.
    return {"braking_distance_10_m": distance,
            "braking_mean_decel_mps2": BRAKE_START_SPEED ** 2 / (2.0 * distance),
            "braking_time_s": stop_time[0]}


def fit_circle(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares circle through 2-D points (algebraic fit): centre and radius."""
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 3:
        raise ValueError(f"fit_circle needs an (N >= 3, 2) array, got shape {pts.shape}")
    a = np.column_stack([2 * pts, np.ones(len(pts))])
    b = (pts ** 2).sum(axis=1)
    (cx, cy, c), *_ = np.linalg.lstsq(a, b, rcond=None)
    return np.array([cx, cy]), float(math.sqrt(c + cx * cx + cy * cy))


def turning_test(track: FlatTrack) -> dict[str, float]:
    """Full left steer at 3 m/s (held by a PI speed loop): steady rear-axle radius and peak roll."""
    track.reset(speed=TURN_SPEED)
    bus, physics = track.bus, track.physics
    peak_roll = [0.0]
    path: list[np.ndarray] = []
    integral = 0.0

    def record(ph) -> None:
        peak_roll[0] = max(peak_roll[0], abs(float(bus.roll_pitch(ph)[0])))

    n_settle = _n_control_steps(TURN_SETTLE_S)
    for i in range(n_settle + _n_control_steps(TURN_FIT_S)):
        error = TURN_SPEED - bus.forward_speed(physics)
        integral = min(max(integral + 0.1 * error, -2.0), 2.0)
        effort = 0.8 * error + 0.3 * integral
        throttle = min(max(effort, 0.0), 1.0)
        brake = min(max(-effort, 0.0), 1.0)
        track.control_step([throttle, brake, 1.0], record)
        if i >= n_settle:
            path.append(bus.pose(physics)[:2].copy())
    _, radius = fit_circle(np.array(path))
    return {"turn_radius_3mps_m": radius, "peak_roll_deg": math.degrees(peak_roll[0]),
            "turn_speed_mps": bus.forward_speed(physics)}


def rest_test(track: FlatTrack) -> dict[str, float]:
    """Brake held for 10 s on flat ground: how far the rear-axle origin moves, and final roll/pitch."""
    track.reset()
    bus, physics = track.bus, track.physics
    start = physics.data.xpos[physics.bind(bus.chassis_body).element_id].copy()
    for _ in range(_n_control_steps(REST_S)):
        track.control_step([0.0, 1.0, 0.0])
    end = physics.data.xpos[physics.bind(bus.chassis_body).element_id]
    roll, pitch = bus.roll_pitch(physics)
    return {"rest_drift_m": float(np.linalg.norm(end - start)),
            "rest_roll_deg": math.degrees(abs(roll)), "rest_pitch_deg": math.degrees(abs(pitch))}


def run_vehicle_report(spec: MinibusSpec | None = None) -> dict[str, Any]:
    """Run every manoeuvre on a fresh test track and return the measured numbers plus the spec used."""
    spec = spec if spec is not None else MinibusSpec()
    track = FlatTrack(spec)
    report: dict[str, Any] = {}
    report.update(acceleration_test(track))
    report.update(braking_test(track))
    report.update(turning_test(track))
    report["kinematic_turn_radius_m"] = spec.kinematic_turn_radius
    report.update(rest_test(track))
    report["spec"] = dataclasses.asdict(spec)
    return report


def measure_step_cost(n_steps: int = 4000, repeats: int = 3, spec: MinibusSpec | None = None) -> dict[str, float]:
    """Wall-clock cost (microseconds) of the bus alone cruising in a turn: one raw ``mj_step``, one
    dm_control ``Physics.step`` (adds its state checks), and one call of the bus's substep hook.

    Each is the best of ``repeats`` runs of ``n_steps`` (other processes only ever add time). Kept out of
    the vehicle report because timings are not deterministic.
    """
    if n_steps < 1 or repeats < 1:
        raise ValueError(f"n_steps and repeats must be positive, got {n_steps!r}, {repeats!r}")
    import mujoco

    track = FlatTrack(spec)
    bus, physics = track.bus, track.physics
    model, data = physics.model.ptr, physics.data.ptr

    def best(fn) -> float:
        times = []
        for _ in range(repeats):
            track.reset(speed=5.0)
            bus.apply_action(physics, [0.2, 0.0, 0.3])
            for _ in range(200):
                mujoco.mj_step(model, data)
            t0 = time.perf_counter()
            for _ in range(n_steps):
                fn()
            times.append((time.perf_counter() - t0) / n_steps * 1e6)
        return min(times)

    return {"mj_step_us": best(lambda: mujoco.mj_step(model, data)),
            "physics_step_us": best(physics.step),
            "substep_hook_us": best(lambda: bus.before_substep(physics))}


def write_vehicle_report(path, spec: MinibusSpec | None = None) -> dict[str, Any]:
    """Run the report and write it as JSON (atomically); what ``unicve-sim vehicle-report --json`` does."""
    from unicve_sim.io import atomic_write_json

    report = run_vehicle_report(spec)
    atomic_write_json(path, report)
    return report


def main(argv: Sequence[str] | None = None) -> int:
    import argparse
    import json

    parser = argparse.ArgumentParser(prog="unicve-sim vehicle-report", description=__doc__.splitlines()[0])
    parser.add_argument("--json", dest="json_path", default=None, help="write the report here")
    parser.add_argument("--step-cost", action="store_true", help="also time one physics step")
    args = parser.parse_args(argv)
    report = write_vehicle_report(args.json_path) if args.json_path else run_vehicle_report()
    print(json.dumps({k: v for k, v in report.items() if k != "spec"}, indent=2, sort_keys=True))
    if args.step_cost:
        print(json.dumps(measure_step_cost(), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
