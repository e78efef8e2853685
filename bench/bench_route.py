"""Whole episodes, every stretch: what a training run actually gets from the simulator.

``bench_env`` times blocks of steps from a reset, i.e. the first seconds of each task. A learning run
drives whole episodes: on ``bus_route`` the left-turn stream, the bus stop, the narrow road, the
crosswalk and the overtaking, each with its own actors awake. Here every task is driven to its end by
the expert (several seeds); only ``env.step`` is timed (thread CPU time), the expert's ``act`` is timed
beside it, and the steps are binned by the scenario stretch the bus is in. MuJoCo's own share is timed
inside the same steps (the thread CPU time of every ``physics.step`` the environment makes): over a
whole episode a replay of recorded controls on a fresh ``MjData`` (``bench_env``'s method) drifts away
from the episode, because the environment also teleports dormant pedestrians and switches their
collisions, and it once blew up (a QACC warning) where the episode itself ran clean.

Peers run interleaved with ours (ours, peer, peer, ours, ...), one round per seed, because runs
minutes apart drift by tens of per cent on a shared machine; the ratio is taken per round.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from bench.bench_env import PEERS, bench_peer, make_env, make_expert
from bench.harness import machine_info, markdown_table, single_thread_env, target

ROUTE = "bus_route"
SCENARIO_TASKS = ("unprotected_left_turn", "bus_stop_pickup", "narrow_road_encounter", "crosswalk_yield",
                  "overtake_lane_change")
#: the first simulated seconds from a reset: what ``bench_env`` measures, kept as a labelled row
FIRST_S = 20.0


def stretch_of(task, route_s: float) -> str:
    """Name of the scenario whose span holds ``route_s`` ("between" outside them; "route" for a task
    without scenarios)."""
    scenarios = getattr(task, "scenarios", None)
    if not scenarios:
        return "route"
    for sc in scenarios:
        if sc.s_start <= route_s <= sc.s_end:
            return sc.name
    return "between"


def drive_episode(env, driver, seed: int) -> dict[str, Any]:
    """One whole episode from ``reset(seed=...)``: per-step CPU seconds of ``env.step``, of the
    ``physics.step`` calls inside it, and of the driver, and the stretch each step started in."""
    from unicve_sim.constants import CONTROL_TIMESTEP

    ts = env.reset(seed=seed)
    driver.reset(env)
    physics = env.physics  # after the reset: the first one builds the physics
    inner = physics.step
    spent = [0.0]

    def timed_step(nstep: int = 1) -> None:
        c0 = time.thread_time()
        try:
            inner(nstep)
        finally:
            spent[0] += time.thread_time() - c0

    step_s, phys_s, act_s, where = [], [], [], []
    task = env.task
    physics.step = timed_step
    try:
        while not ts.last():
            where.append(stretch_of(task, task.world.route_s))
            spent[0] = 0.0
            c0 = time.thread_time()
            a = driver.act(ts)
            c1 = time.thread_time()
            ts = env.step(a)
            c2 = time.thread_time()
            act_s.append(c1 - c0)
            step_s.append(c2 - c1)
            phys_s.append(spent[0])
    finally:
        del physics.step  # the class's method again
    warnings = int(np.sum(physics.data.warning.number))
    return {"seed": seed, "steps": len(step_s), "sim_s": len(step_s) * CONTROL_TIMESTEP,
            "status": task.monitor.status.value, "mujoco_warnings": warnings,
            "step_s": np.array(step_s), "physics_s": np.array(phys_s), "act_s": np.array(act_s), "where": where}


def summarize(name: str, episodes: list[dict[str, Any]], label: str | None = None) -> list[dict[str, Any]]:
    """Rows: the whole episodes, the first FIRST_S seconds, and each stretch."""
    from unicve_sim.constants import CONTROL_TIMESTEP, N_SUBSTEPS

    step = np.concatenate([e["step_s"] for e in episodes])
    phys = np.concatenate([e["physics_s"] for e in episodes])
    act = np.concatenate([e["act_s"] for e in episodes])
    where = [w for e in episodes for w in e["where"]]
    per_ep = [CONTROL_TIMESTEP * e["steps"] / e["step_s"].sum() for e in episodes if e["steps"]]
    label = label or name

    def row(stretch: str, mask: np.ndarray) -> dict[str, Any]:
        n = int(mask.sum())
        if n == 0:
            return {}
        ms, phys_ms = 1e3 * step[mask].mean(), 1e3 * phys[mask].mean()
        return {"task": label, "stretch": stretch, "steps": n, "sim_s_per_wall_s": CONTROL_TIMESTEP / step[mask].mean(),
                "env_step_ms": ms, "physics_ms_per_step": phys_ms, "substep_us": 1e3 * phys_ms / N_SUBSTEPS,
                "python_ms_per_step": ms - phys_ms, "overhead_ratio": ms / phys_ms if phys_ms > 0 else float("nan"),
                "expert_act_ms": 1e3 * act[mask].mean()}

    first = np.concatenate([np.arange(e["steps"]) < round(FIRST_S / CONTROL_TIMESTEP) for e in episodes])
    rows = [row("whole episode", np.ones(len(step), bool))]
    rows[0].update(episodes=len(episodes), sim_s_per_wall_s_spread=float(np.std(per_ep)) if per_ep else 0.0,
                   statuses=", ".join(sorted({str(e["status"]) for e in episodes})),
                   mujoco_warnings=sum(e["mujoco_warnings"] for e in episodes))
    rows.append(row(f"first {FIRST_S:g} s (bench_env's blocks)", first))
    names = list(dict.fromkeys(where))
    if names != ["route"]:
        for s in names:
            rows.append(row(s, np.array([w == s for w in where])))
    return [r for r in rows if r]


def bench_task(name: str, seeds: Sequence[int], options: dict | None = None,
               label: str | None = None) -> list[dict[str, Any]]:
    """Whole episodes of ``name`` (one compiled environment, episode k seeded ``seeds[k]``)."""
    env = make_env(name, seed=int(seeds[0]), **(options or {}))
    drv = make_expert()
    episodes = [drive_episode(env, drv, int(s)) for s in seeds]
    env.close()
    return summarize(name, episodes, label)


def run(tasks: Sequence[str], route_seeds: Sequence[int], task_seeds: Sequence[int], bev_seeds: Sequence[int],
        peer_seconds: float, progress: Callable[[str], None] = print) -> dict[str, Any]:
    single_thread_env()
    rows: list[dict[str, Any]] = []
    rounds: list[dict[str, Any]] = []
    route_eps: list[list[dict[str, Any]]] = []
    # bus_route, one episode a round, each round followed by the peers
    if ROUTE in tasks:
        env = make_env(ROUTE, seed=int(route_seeds[0]))
        drv = make_expert()
        for s in route_seeds:
            progress(f"  {ROUTE} seed {s} ...")
            ep = drive_episode(env, drv, int(s))
            route_eps.append([ep])
            ours = 0.1 * ep["steps"] / ep["step_s"].sum()
            rnd = {"round": len(rounds), "seed": int(s), "ours_sim_s_per_wall_s": ours}
            for p in PEERS if peer_seconds > 0 else ():
                progress(f"  {p} ({peer_seconds:g} s) ...")
                r = bench_peer(p, peer_seconds)
                if "sim_s_per_wall_s" in r:
                    rnd[f"{p}_sim_s_per_wall_s"] = r["sim_s_per_wall_s"]
                    rnd[f"ours_over_{p}"] = ours / r["sim_s_per_wall_s"]
                else:
                    rnd[f"{p}_note"] = r.get("note", "")
            rounds.append(rnd)
        env.close()
        rows += summarize(ROUTE, [e for eps in route_eps for e in eps])
        progress(f"  {ROUTE} with profiles off (the RL environment's setting), seeds {list(route_seeds)} ...")
        rows += bench_task(ROUTE, route_seeds, {"record_profiles": False}, label=f"{ROUTE} (profiles off: the RL env)")[:1]
        if bev_seeds:
            progress(f"  {ROUTE} + bev, seeds {list(bev_seeds)} ...")
            rows += bench_task(ROUTE, bev_seeds, {"sensors": ("bev",)}, label=f"{ROUTE} + bev")[:1]
    for name in tasks:
        if name == ROUTE:
            continue
        progress(f"  {name} seeds {list(task_seeds)} ...")
        rows += bench_task(name, task_seeds)[:1]
    peers = {}
    for p in PEERS:
        vals = [r[f"{p}_sim_s_per_wall_s"] for r in rounds if f"{p}_sim_s_per_wall_s" in r]
        ratios = [r[f"ours_over_{p}"] for r in rounds if f"ours_over_{p}" in r]
        if vals:
            peers[p] = {"sim_s_per_wall_s_median": float(np.median(vals)), "ours_over_peer_median": float(np.median(ratios)),
                        "ours_over_peer_min": float(np.min(ratios)), "rounds": len(vals)}
    targets = []
    whole = next((r for r in rows if r["task"] == ROUTE and r["stretch"] == "whole episode"), None)
    if whole:
        targets += [target(f"{ROUTE} whole route, state obs: sim s per wall s", whole["sim_s_per_wall_s"], ">=", 30.0),
                    target(f"{ROUTE} whole route: expert act (ms a step)", whole["expert_act_ms"], "<=", 1.0, " ms"),
                    target(f"{ROUTE} whole route: env step / physics", whole["overhead_ratio"], "<=", 1.33, "x")]
    bev = next((r for r in rows if r["task"] == f"{ROUTE} + bev"), None)
    if bev:
        targets.append(target(f"{ROUTE} whole route, BEV on: sim s per wall s", bev["sim_s_per_wall_s"], ">=", 20.0))
    if "intersection-v0" in peers:
        targets.append(target(f"{ROUTE} whole route / highway-env intersection-v0 (interleaved, median of rounds)",
                              peers["intersection-v0"]["ours_over_peer_median"], ">=", 2.0, "x"))
    return {"machine": machine_info(), "load_average": list(os.getloadavg()),
            "config": {"route_seeds": list(route_seeds), "task_seeds": list(task_seeds), "bev_seeds": list(bev_seeds),
                       "peer_seconds": peer_seconds, "driver": "expert", "observations": "state (BEV row: bev on)",
                       "clock": "thread CPU time of env.step only (the expert's act timed beside it)"},
            "rows": rows, "rounds": rounds, "peers": peers, "targets": targets}


ROW_COLS = ["task", "stretch", "steps", "sim_s_per_wall_s", "env_step_ms", "physics_ms_per_step", "substep_us",
            "python_ms_per_step", "overhead_ratio", "expert_act_ms", "statuses", "mujoco_warnings"]


def print_report(res: dict[str, Any]) -> None:
    print(f"load average {', '.join(f'{x:.1f}' for x in res['load_average'])}; clock: {res['config']['clock']}\n")
    print(markdown_table(res["rows"], ROW_COLS))
    if res["rounds"]:
        print()
        print(markdown_table(res["rounds"], list(res["rounds"][0])))
    print()
    print(markdown_table(res["targets"], ["target", "measured", "bar", "met"]))


def main(argv: Sequence[str] | None = None) -> int:
    from unicve_sim.io import atomic_write_json

    p = argparse.ArgumentParser(prog="bench_route", description=__doc__)
    p.add_argument("--tasks", nargs="*", default=[ROUTE, *SCENARIO_TASKS],
                   help="tasks driven to their end (default: bus_route and the five scenario tasks)")
    p.add_argument("--route-seeds", type=int, nargs="*", default=[0, 1, 2],
                   help="bus_route seeds, one interleaved round each (default: %(default)s)")
    p.add_argument("--task-seeds", type=int, nargs="*", default=[0, 1], help="seeds of the other tasks (default: %(default)s)")
    p.add_argument("--bev-seeds", type=int, nargs="*", default=[0], help="bus_route seeds with the BEV on (default: %(default)s)")
    p.add_argument("--peer-seconds", type=float, default=8.0, help="seconds of each peer per round (0: skip; default: %(default)s)")
    p.add_argument("--quick", action="store_true", help="seconds-long smoke run: one short task, no peers")
    p.add_argument("--json", help="write the results here")
    a = p.parse_args(argv)
    if a.quick:
        res = run(["car_following"], [0], [0], [], 0.0)
        res["quick"] = True
    else:
        res = run(a.tasks, a.route_seeds, a.task_seeds, a.bev_seeds, a.peer_seconds)
    print_report(res)
    if a.json:
        atomic_write_json(a.json, res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
