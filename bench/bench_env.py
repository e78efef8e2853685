"""Environment throughput against MuJoCo's own limit, and against highway-env in the same run.

For each task: the raw ``mujoco.mj_step`` loop on the task's compiled model (no Python task logic)
beside the full environment step of the same scene driven by the pure-pursuit driver (only
``env.step`` is timed), so the overhead of our Python is a measured ratio. Peers run in the same
process on the same machine, rendering off.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any, Sequence

import numpy as np

from bench.harness import machine_info, markdown_table, single_thread_env, target, time_calls

PEERS = ("intersection-v0", "highway-fast-v0")


def raw_physics_substep_s(env, substeps: int, repeats: int) -> float:
    """Seconds per bare ``mj_step`` on a copy of the task's state after a reset."""
    import mujoco

    m = env.physics.model.ptr
    d = mujoco.MjData(m)
    src = env.physics.data.ptr
    d.qpos[:], d.qvel[:], d.act[:], d.ctrl[:] = src.qpos, src.qvel, src.act, src.ctrl
    d.mocap_pos[:], d.mocap_quat[:] = src.mocap_pos, src.mocap_quat
    mujoco.mj_forward(m, d)
    return time_calls(lambda: mujoco.mj_step(m, d), substeps, repeats).median


def env_step_s(env, driver, steps: int, repeats: int) -> tuple[float, dict[str, float]]:
    """Median seconds per ``env.step`` (driver time excluded) over blocks of ``steps`` steps."""
    per_block = []
    for _ in range(repeats + 1):
        ts = env.reset()
        driver.reset(env)
        spent = 0.0
        for _ in range(steps):
            a = driver.act(ts)
            t0 = time.perf_counter()
            ts = env.step(a)
            spent += time.perf_counter() - t0
            if ts.last():
                ts = env.reset()
                driver.reset(env)
        per_block.append(spent / steps)
    per_block = per_block[1:]  # first block is warm-up
    q = np.percentile(per_block, [25, 50, 75])
    return float(q[1]), {"iqr_s": float(q[2] - q[0]), "min_s": float(min(per_block))}


def bench_task(name: str, steps: int, repeats: int, options: dict | None = None) -> dict[str, Any]:
    import tasks
    from agents.drivers import make_driver
    from unicve_sim.constants import CONTROL_TIMESTEP, N_SUBSTEPS

    env = tasks.load(name, seed=0, **(options or {}))
    env.reset()
    drv = make_driver("expert") if "expert" in _drivers() else make_driver("pure_pursuit")
    step_s, spread = env_step_s(env, drv, steps, repeats)
    raw_s = raw_physics_substep_s(env, steps * N_SUBSTEPS, repeats)
    task = env.task
    return {"task": name, "actors": len(getattr(task, "actor_sources", [])) and task.world.n_actors,
            "ngeom": int(env.physics.model.ngeom), "env_steps_per_s": 1.0 / step_s,
            "sim_s_per_wall_s": CONTROL_TIMESTEP / step_s, "raw_substep_us": raw_s * 1e6,
            "raw_sim_s_per_wall_s": 0.005 / raw_s, "overhead_ratio": step_s / (N_SUBSTEPS * raw_s),
            "env_step_ms": step_s * 1e3, "env_step_iqr_ms": spread["iqr_s"] * 1e3, "driver": drv.__class__.__name__}


def _drivers() -> list[str]:
    from agents.drivers import driver_names

    return driver_names()


def bench_peer(name: str, seconds: float) -> dict[str, Any]:
    try:
        import gymnasium as gym
        import highway_env  # noqa: F401
    except ImportError as e:
        return {"peer": f"highway-env {name}", "note": f"not installed ({e}); `pip install -e '.[bench]'`"}
    env = gym.make(name, render_mode=None)
    env.reset(seed=0)
    cfg = env.unwrapped.config
    sim_per_step = 1.0 / cfg["policy_frequency"]
    rng = np.random.default_rng(0)
    env.action_space.seed(0)
    for _ in range(3):  # warm-up
        env.step(env.action_space.sample())
    n, spent, t_end = 0, 0.0, time.perf_counter() + seconds
    while time.perf_counter() < t_end:
        a = env.action_space.sample()
        t0 = time.perf_counter()
        _, _, term, trunc, _ = env.step(a)
        spent += time.perf_counter() - t0
        n += 1
        if term or trunc:
            env.reset(seed=int(rng.integers(1 << 30)))
    env.close()
    step_s = spent / n
    return {"peer": f"highway-env {name}", "env_steps_per_s": 1.0 / step_s, "sim_s_per_wall_s": sim_per_step / step_s,
            "sim_s_per_step": sim_per_step, "steps_timed": n}


def run(task_names: Sequence[str] | None = None, steps: int = 200, repeats: int = 3,
        peer_seconds: float = 10.0) -> dict[str, Any]:
    import tasks

    single_thread_env()
    names = list(task_names or tasks.names())
    rows = [bench_task(n, steps, repeats) for n in names]
    peers = [bench_peer(p, peer_seconds) for p in PEERS] if peer_seconds > 0 else []
    peers.append({"peer": "MetaDrive 0.4.3", "note": "not measured: it downloads its assets at first start, "
                                                      "which fails on a machine without internet"})
    targets = []
    by_name = {r["task"]: r for r in rows}
    dense = by_name.get("bus_route") or max(rows, key=lambda r: r["ngeom"])
    targets.append(target(f"{dense['task']} sim s per wall s", dense["sim_s_per_wall_s"], ">=", 50.0))
    targets.append(target(f"{dense['task']} env step / raw physics", dense["overhead_ratio"], "<=", 1.25, "x"))
    inter = next((p for p in peers if p["peer"].endswith("intersection-v0") and "sim_s_per_wall_s" in p), None)
    if inter:
        ratio = dense["sim_s_per_wall_s"] / inter["sim_s_per_wall_s"]
        targets.append(target(f"{dense['task']} / highway-env intersection-v0", ratio, ">=", 4.0, "x"))
    return {"machine": machine_info(), "config": {"steps": steps, "repeats": repeats, "peer_seconds": peer_seconds,
                                                  "observations": "state only"},
            "tasks": rows, "peers": peers, "targets": targets}


def print_report(res: dict[str, Any]) -> None:
    print(f"CPU: {res['machine']['cpu']} ({res['machine']['cores']} cores)")
    print(markdown_table(res["tasks"], ["task", "ngeom", "env_steps_per_s", "sim_s_per_wall_s", "raw_substep_us",
                                        "raw_sim_s_per_wall_s", "overhead_ratio"]))
    print()
    print(markdown_table(res["peers"], ["peer", "env_steps_per_s", "sim_s_per_wall_s", "note"]))
    print()
    print(markdown_table(res["targets"], ["target", "measured", "bar", "met"]))


def main(argv: Sequence[str] | None = None) -> int:
    from unicve_sim.io import atomic_write_json

    p = argparse.ArgumentParser(prog="bench_env", description=__doc__)
    p.add_argument("--tasks", nargs="*")
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--peer-seconds", type=float, default=10.0)
    p.add_argument("--json")
    a = p.parse_args(argv)
    res = run(a.tasks, a.steps, a.repeats, a.peer_seconds)
    print_report(res)
    if a.json:
        atomic_write_json(a.json, res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
