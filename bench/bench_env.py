"""Environment throughput against MuJoCo's own limit, and against highway-env in the same run.

These are blocks of steps from a reset: the first seconds of each task (labelled so in every row).
What a whole episode gets, every stretch of the route included, is ``bench/bench_route.py``.

For each task: the full environment step driven by the expert (only ``env.step`` is timed) beside the
raw ``mujoco.mj_step`` loop on the task's compiled model, replaying the same episode stretch (the
state at the start of each timed block and the controls of every step; no Python task logic), so the
overhead of our Python is a measured ratio of the same scene over the same simulated seconds. The
dense scene of the targets is ``bus_route`` when it is registered, else the crowd (10 NPC cars and 6
articulated pedestrians on the passenger route, always timed as a reference); the dense scene is also
timed with each sensor family on. Peers run in the
same process on the same machine, rendering off.

Two clocks: the thread's CPU time (``time.thread_time``), which is what one core spends whatever else
runs on a shared machine, and wall time. Targets use CPU time (both clocks are reported, with the
load average).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from bench.harness import machine_info, markdown_table, single_thread_env, target

PEERS = ("intersection-v0", "highway-fast-v0")
#: the dense scene when bus_route is not registered: (cars, pedestrians) of the crowd task
CROWD_SIZES = (10, 6)
SENSOR_FAMILIES = ("lidar", "cameras", "radar", "bev")


def _med(x: Sequence[float]) -> float:
    return float(np.median(x))


def _iqr(x: Sequence[float]) -> float:
    q = np.percentile(x, [25, 75])
    return float(q[1] - q[0])


def crowd_name(n_cars: int, n_pedestrians: int) -> str:
    return f"crowd_{n_cars}c_{n_pedestrians}p"


def make_env(name: str, seed: int = 0, **options):
    """A registered task, or ``crowd_<N>c_<M>p`` (the crowd task with N cars and M pedestrians)."""
    if name.startswith("crowd_"):
        from tasks.scenarios.crowd import crowd_environment

        try:
            cars, peds = (int(p[:-1]) for p in name.split("_")[1:3])
        except ValueError:
            raise ValueError(f"crowd task names look like crowd_10c_6p, got {name!r}") from None
        return crowd_environment(cars, peds, seed=seed, **options)
    import tasks

    return tasks.load(name, seed=seed, **options)


def make_expert():
    from agents.drivers import driver_names, make_driver

    return make_driver("expert") if "expert" in driver_names() else make_driver("pure_pursuit")


class _Replay:
    """What the raw-physics replay needs: the state at the start of each timed block and, per physics
    chunk, the controls and the spring anchors the Python hooks left for it."""

    def __init__(self) -> None:
        self.blocks: list[tuple[dict[str, np.ndarray], list[tuple[int, np.ndarray, np.ndarray]]]] = []
        self._recording = False

    def attach(self, env) -> None:
        """Record every ``physics.step(n)`` the environment makes (n substeps, ctrl, qpos_spring)."""
        physics = env.physics
        step = physics.step

        def recording_step(nstep: int = 1):
            if self._recording and self.blocks:
                self.blocks[-1][1].append((int(nstep), physics.data.ptr.ctrl.copy(),
                                           physics.model.ptr.qpos_spring.copy()))
            return step(nstep)

        physics.step = recording_step

    def start_block(self, physics) -> None:
        d, m = physics.data.ptr, physics.model.ptr
        state = {"qpos": d.qpos.copy(), "qvel": d.qvel.copy(), "act": d.act.copy(), "time": np.array(d.time),
                 "qpos_spring": m.qpos_spring.copy(), "dof_frictionloss": m.dof_frictionloss.copy()}
        self.blocks.append((state, []))
        self._recording = True

    @property
    def substeps(self) -> int:
        return sum(n for _, chunks in self.blocks for n, _, _ in chunks)


def time_env_steps(env, driver, steps: int, repeats: int, replay: _Replay | None = None) -> dict[str, float]:
    """Seconds per ``env.step`` (driver excluded), CPU and wall: median and IQR over ``repeats`` blocks of
    ``steps`` steps after one warm-up block. Each block starts from a reset."""
    cpu, wall = [], []
    if replay is not None:
        replay.attach(env)
    for r in range(repeats + 1):
        ts = env.reset()
        driver.reset(env)
        if replay is not None and r:
            replay.start_block(env.physics)
        c = w = 0.0
        for _ in range(steps):
            a = driver.act(ts)
            w0, c0 = time.perf_counter(), time.thread_time()
            ts = env.step(a)
            c += time.thread_time() - c0
            w += time.perf_counter() - w0
            if ts.last():
                ts = env.reset()
                driver.reset(env)
                if replay is not None and r:
                    replay.start_block(env.physics)
        if r:
            cpu.append(c / steps)
            wall.append(w / steps)
    if replay is not None:
        replay._recording = False
    return {"cpu_s": _med(cpu), "cpu_iqr_s": _iqr(cpu), "wall_s": _med(wall), "wall_iqr_s": _iqr(wall),
            "cpu_min_s": float(min(cpu))}


def time_raw_physics(env, replay: _Replay) -> dict[str, float]:
    """Seconds per bare ``mj_step`` replaying the recorded blocks on a fresh MjData of the same model
    (CPU and wall; median over blocks): each chunk's controls and spring anchors, and MuJoCo's sleeping
    as the environment runs it (the same wake bookkeeping, a few microseconds of numpy a chunk). The
    model's run-time parameters are restored afterwards."""
    import mujoco

    from unicve_sim.sleep import TreeSleep

    m = env.physics.model.ptr
    keep = {"qpos_spring": m.qpos_spring.copy(), "dof_frictionloss": m.dof_frictionloss.copy()}
    d = mujoco.MjData(m)
    sleep = TreeSleep(m, d, env.sleep.config, tuple(int(b) for b in env.sleep.never_bodies))
    cpu, wall = [], []
    try:
        for state, chunks in replay.blocks:
            if not chunks:
                continue
            d.qpos[:], d.qvel[:], d.act[:] = state["qpos"], state["qvel"], state["act"]
            d.time = float(state["time"])
            m.qpos_spring[:] = state["qpos_spring"]
            m.dof_frictionloss[:] = state["dof_frictionloss"]
            mujoco.mj_forward(m, d)
            w0, c0 = time.perf_counter(), time.thread_time()
            for nstep, ctrl, spring in chunks:
                d.ctrl[:] = ctrl
                m.qpos_spring[:] = spring
                sleep.wake_changed()
                mujoco.mj_step(m, d, nstep)
            n = sum(c[0] for c in chunks)
            cpu.append((time.thread_time() - c0) / n)
            wall.append((time.perf_counter() - w0) / n)
    finally:
        m.qpos_spring[:] = keep["qpos_spring"]
        m.dof_frictionloss[:] = keep["dof_frictionloss"]
    return {"cpu_s": _med(cpu), "wall_s": _med(wall)}


def bench_task(name: str, steps: int, repeats: int, options: dict | None = None,
               label: str | None = None) -> dict[str, Any]:
    from unicve_sim.constants import CONTROL_TIMESTEP, N_SUBSTEPS, PHYSICS_TIMESTEP

    env = make_env(name, **(options or {}))
    env.reset()
    drv = make_expert()
    replay = _Replay()
    step = time_env_steps(env, drv, steps, repeats, replay)
    raw = time_raw_physics(env, replay)
    awake = _awake_fraction(env, drv, min(steps, 100))
    m = env.physics.model
    w = env.task.world
    row = {"task": label or name, "stretch": f"first {steps * CONTROL_TIMESTEP:g} s from a reset",
           "actors": int(w.n_actors), "nv": int(m.nv), "ngeom": int(m.ngeom),
           "env_steps_per_s": 1.0 / step["cpu_s"], "sim_s_per_wall_s": CONTROL_TIMESTEP / step["cpu_s"],
           "sim_s_per_wall_s_wallclock": CONTROL_TIMESTEP / step["wall_s"],
           "env_step_ms": step["cpu_s"] * 1e3, "env_step_iqr_ms": step["cpu_iqr_s"] * 1e3,
           "env_step_wall_ms": step["wall_s"] * 1e3, "raw_substep_us": raw["cpu_s"] * 1e6,
           "raw_substep_wall_us": raw["wall_s"] * 1e6, "raw_sim_s_per_wall_s": PHYSICS_TIMESTEP / raw["cpu_s"],
           "python_ms_per_step": (step["cpu_s"] - N_SUBSTEPS * raw["cpu_s"]) * 1e3,
           "overhead_ratio": step["cpu_s"] / (N_SUBSTEPS * raw["cpu_s"]),
           "overhead_ratio_wallclock": step["wall_s"] / (N_SUBSTEPS * raw["wall_s"]),
           "awake_dof_fraction": awake, "driver": drv.__class__.__name__,
           "options": {k: (v if isinstance(v, (int, float, str, bool, tuple, list)) else repr(v))
                       for k, v in (options or {}).items()}}
    env.close()
    return row


def _awake_fraction(env, driver, steps: int) -> float:
    """Mean share of dofs MuJoCo integrates (the rest sleep) over ``steps`` steps from a reset."""
    ts = env.reset()
    driver.reset(env)
    shares = []
    for _ in range(steps):
        ts = env.step(driver.act(ts))
        shares.append(env.sleep.awake_fraction())
        if ts.last():
            break
    return float(np.mean(shares)) if shares else 1.0


def bench_peer(name: str, seconds: float) -> dict[str, Any]:
    try:
        import gymnasium as gym
        import highway_env  # noqa: F401
    except ImportError as e:
        return {"peer": f"highway-env {name}", "note": f"not installed ({e}); `pip install -e '.[bench]'`"}
    import importlib.metadata

    env = gym.make(name, render_mode=None)
    env.reset(seed=0)
    cfg = env.unwrapped.config
    sim_per_step = 1.0 / cfg["policy_frequency"]
    rng = np.random.default_rng(0)
    env.action_space.seed(0)
    for _ in range(3):  # warm-up
        env.step(env.action_space.sample())
    n, cpu, wall, t_end = 0, 0.0, 0.0, time.perf_counter() + seconds
    while time.perf_counter() < t_end or n < 3:
        a = env.action_space.sample()
        w0, c0 = time.perf_counter(), time.thread_time()
        _, _, term, trunc, _ = env.step(a)
        cpu += time.thread_time() - c0
        wall += time.perf_counter() - w0
        n += 1
        if term or trunc:
            env.reset(seed=int(rng.integers(1 << 30)))
    env.close()
    return {"peer": f"highway-env {importlib.metadata.version('highway-env')} {name}",
            "env_steps_per_s": n / cpu, "sim_s_per_wall_s": sim_per_step * n / cpu,
            "sim_s_per_wall_s_wallclock": sim_per_step * n / wall, "sim_s_per_step": sim_per_step,
            "steps_timed": n, "config": "default (rendering off)"}


def dense_task_name() -> tuple[str, str]:
    """(task, why): bus_route when registered, else the crowd with CROWD_SIZES."""
    import tasks

    if "bus_route" in tasks.names():
        return "bus_route", "the full passenger route"
    return crowd_name(*CROWD_SIZES), ("bus_route is not registered yet: the crowd task (the passenger route with "
                                      f"{CROWD_SIZES[0]} NPC cars and {CROWD_SIZES[1]} articulated pedestrians)")


def run(task_names: Sequence[str] | None = None, steps: int = 200, repeats: int = 3, peer_seconds: float = 10.0,
        sensor_steps: int = 30, dense: tuple[str, str] | None = None,
        progress: Callable[[str], None] = print) -> dict[str, Any]:
    """Every task (default: all registered) plus the dense scene ``(name, why)`` (default:
    :func:`dense_task_name`), the dense scene with each sensor family, the peers, and the targets."""
    import tasks

    single_thread_env()
    dense, why = dense or dense_task_name()
    names = list(task_names) if task_names is not None else list(tasks.names())
    if dense not in names:
        names.append(dense)
    if task_names is None and crowd_name(*CROWD_SIZES) not in names:  # the 10 cars + 6 pedestrians reference
        names.append(crowd_name(*CROWD_SIZES))
    rows = []
    for n in names:
        progress(f"  {n} ...")
        rows.append(bench_task(n, steps, repeats))
    by_name = {r["task"]: r for r in rows}
    # the same dense scene without MuJoCo sleeping and with every pedestrian simulated: the "before"
    from unicve_sim.sleep import SleepConfig

    progress(f"  {dense} (sleep off, every pedestrian simulated) ...")
    rows.append(bench_task(dense, steps, repeats, {"sleep": SleepConfig(enabled=False),
                                                   "pedestrian_physics_radius_m": float("inf")},
                           label=f"{dense} (sleep off, all pedestrians simulated)"))
    sensor_rows = []
    if sensor_steps > 0:
        for fam in SENSOR_FAMILIES:
            progress(f"  {dense} + {fam} ...")
            try:
                sensor_rows.append(bench_task(dense, sensor_steps, 2, {"sensors": (fam,)}, label=f"{dense} + {fam}"))
            except Exception as e:  # noqa: BLE001 (a family that cannot run here is reported, the others still run)
                sensor_rows.append({"task": f"{dense} + {fam}", "note": f"failed: {type(e).__name__}: {e}"})
    peers = [bench_peer(p, peer_seconds) for p in PEERS] if peer_seconds > 0 else []
    peers.append({"peer": "MetaDrive 0.4.3", "note": "not measured: it downloads its assets at first start, "
                                                      "which fails on a machine without internet"})
    d = by_name[dense]
    targets = [target(f"{dense} sim s per wall s (one core, CPU time)", d["sim_s_per_wall_s"], ">=", 50.0),
               target(f"{dense} env step / raw physics", d["overhead_ratio"], "<=", 1.25, "x")]
    inter = next((p for p in peers if p["peer"].endswith("intersection-v0") and "sim_s_per_wall_s" in p), None)
    if inter:
        for p in peers:
            if "sim_s_per_wall_s" in p:
                p["ours_over_peer"] = d["sim_s_per_wall_s"] / p["sim_s_per_wall_s"]
        targets.append(target(f"{dense} / highway-env intersection-v0", inter["ours_over_peer"], ">=", 4.0, "x"))
    return {"machine": machine_info(), "load_average": list(os.getloadavg()),
            "config": {"steps": steps, "repeats": repeats, "peer_seconds": peer_seconds, "sensor_steps": sensor_steps,
                       "observations": "state only (sensor rows: that family on)", "driver": "expert",
                       "clock": "thread CPU time (wall time beside it)", "dense_task": dense, "dense_why": why},
            "tasks": rows, "sensors": sensor_rows, "peers": peers, "targets": targets}


TASK_COLS = ["task", "stretch", "actors", "nv", "env_steps_per_s", "sim_s_per_wall_s", "env_step_ms", "raw_substep_us",
             "raw_sim_s_per_wall_s", "python_ms_per_step", "overhead_ratio", "sim_s_per_wall_s_wallclock"]


def print_report(res: dict[str, Any]) -> None:
    m = res["machine"]
    print(f"CPU: {m['cpu']} ({m['cores']} cores, {m['cores_usable']} usable); load average "
          f"{', '.join(f'{x:.1f}' for x in res['load_average'])}; clock: {res['config']['clock']}")
    print(f"dense scene: {res['config']['dense_task']} ({res['config']['dense_why']})\n")
    print(markdown_table(res["tasks"], TASK_COLS))
    if res["sensors"]:
        print()
        print(markdown_table(res["sensors"], [c for c in TASK_COLS if c not in ("actors", "nv")] + ["note"]))
    print()
    print(markdown_table(res["peers"], ["peer", "env_steps_per_s", "sim_s_per_wall_s", "ours_over_peer", "note"]))
    print()
    print(markdown_table(res["targets"], ["target", "measured", "bar", "met"]))


def main(argv: Sequence[str] | None = None) -> int:
    from unicve_sim.io import atomic_write_json

    p = argparse.ArgumentParser(prog="bench_env", description=__doc__)
    p.add_argument("--tasks", nargs="*", help="registered tasks or crowd_<N>c_<M>p (default: every task)")
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--peer-seconds", type=float, default=10.0)
    p.add_argument("--sensor-steps", type=int, default=30, help="steps per block with each sensor family (0: skip)")
    p.add_argument("--quick", action="store_true", help="seconds-long smoke run: free_drive and a small crowd")
    p.add_argument("--json")
    a = p.parse_args(argv)
    if a.quick:
        small = (crowd_name(2, 1), "quick run: a small crowd stands in for the dense scene")
        res = run(a.tasks or ["free_drive"], steps=min(a.steps, 10), repeats=1, peer_seconds=min(a.peer_seconds, 1.0),
                  sensor_steps=0, dense=small)
        res["quick"] = True
    else:
        res = run(a.tasks, a.steps, a.repeats, a.peer_seconds, a.sensor_steps)
    print_report(res)
    if a.json:
        atomic_write_json(a.json, res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
