"""Does the unified reward rank drivers the way the driving score does?

Runs every driver on every task through the torchrl environment the learner uses (its reward and episode
rules), one episode per seed, and writes the return of each term, the LB1.0 driving score (DS) and the
extended DS per episode, their means over seeds, and whether mean returns and mean DS order the drivers
alike::

    python -m agents.scripts.reward_ranking --seeds 20 --workers 2 \
        --json docs/learning/reward_ranking.json --md docs/learning/reward_ranking.md
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from agents.worker_pool import worker_pool

TASKS = ("unprotected_left_turn", "bus_stop_pickup", "narrow_road_encounter", "crosswalk_yield",
         "overtake_lane_change", "bus_route")
DRIVERS = ("expert", "no_interaction", "full_throttle")


def run_task(task: str, drivers: tuple[str, ...], seeds: list[int], intention: str = "ground_truth"
             ) -> list[dict[str, Any]]:
    """One environment per task; every (driver, seed) episode starts from ``set_seed(seed)``."""
    from agents.drivers import make_driver
    from agents.rl.envs import DriverPolicy, make_env
    from agents.rl.reward import TERM_NAMES, RewardConfig

    env = make_env(task, seed=seeds[0], reward=RewardConfig(intention=intention))
    rows = []
    for drv in drivers:
        policy = DriverPolicy(make_driver(drv), env)
        for seed in seeds:
            t0 = time.perf_counter()
            env.set_seed(seed)
            td = env.rollout(100_000, policy=policy, break_when_any_done=True)
            rec = env.last_record
            res = rec.result
            ret = {t: float(td["next", "reward_terms", t].sum()) for t in TERM_NAMES}
            rows.append({"task": task, "driver": drv, "seed": seed, "steps": int(td.shape[0]),
                         "return": float(td["next", "reward"].sum()), **{f"return_{t}": v for t, v in ret.items()},
                         "driving_score": res.driving_score, "extended_driving_score": res.extended_driving_score,
                         "route_completion": res.route_completion, "end_reason": env.last_end_reason,
                         "infractions": {k.value: v for k, v in res.infractions.items() if v},
                         "wall_s": time.perf_counter() - t0})
    env.close()
    return rows


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    from agents.rl.reward import TERM_NAMES

    out: dict[str, Any] = {}
    for task in dict.fromkeys(r["task"] for r in rows):
        per = {}
        for drv in dict.fromkeys(r["driver"] for r in rows if r["task"] == task):
            rs = [r for r in rows if r["task"] == task and r["driver"] == drv]
            keys = ["return", *(f"return_{t}" for t in TERM_NAMES), "driving_score", "extended_driving_score",
                    "route_completion"]
            per[drv] = {k: float(np.mean([r[k] for r in rs])) for k in keys}
            per[drv]["return_std"] = float(np.std([r["return"] for r in rs]))
            per[drv]["episodes"] = len(rs)
        by_ret = sorted(per, key=lambda d: -per[d]["return"])
        ok_order = all(per[a]["return"] > per[b]["return"] for a, b in zip(DRIVERS, DRIVERS[1:]) if a in per and b in per)
        # returns must not order two drivers against their DS (ties in DS allow either order)
        agree = {}
        for score in ("driving_score", "extended_driving_score"):
            agree[score] = all(not (per[a][score] > per[b][score] + 1e-9 and per[a]["return"] < per[b]["return"])
                               for a in per for b in per if a != b)
        out[task] = {"drivers": per, "order_by_return": by_ret, "expert_gt_no_interaction_gt_full_throttle": ok_order,
                     "return_order_agrees_with_ds": agree["driving_score"],
                     "return_order_agrees_with_extended_ds": agree["extended_driving_score"]}
    return out


def markdown(summary: dict[str, Any], seeds: list[int], intention: str) -> str:
    lines = [f"Mean over {len(seeds)} seeds ({seeds[0]}..{seeds[-1]}), intention source `{intention}`; "
             "return = r_b + r_h + r_t + r_l (undiscounted), DS and extended DS of the same episodes under the "
             "training episode rules (a collision ends the episode, a 40 s stall without a red light truncates it).",
             "",
             "| task | driver | return (std) | r_b | r_h | r_t | r_l | RC | DS | ext DS |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for task, s in summary.items():
        for drv, v in s["drivers"].items():
            lines.append(f"| {task} | {drv} | {v['return']:.1f} ({v['return_std']:.1f}) | {v['return_r_b']:.1f} | "
                         f"{v['return_r_h']:.1f} | {v['return_r_t']:.1f} | {v['return_r_l']:.1f} | "
                         f"{v['route_completion']:.1f} | {v['driving_score']:.1f} | {v['extended_driving_score']:.1f} |")
    lines += ["", "| task | expert > no_interaction > full_throttle (return) | return order agrees with DS | "
              "with extended DS |", "|---|---|---|---|"]
    yes = {True: "yes", False: "**no**"}
    for task, s in summary.items():
        lines.append(f"| {task} | {yes[s['expert_gt_no_interaction_gt_full_throttle']]} | "
                     f"{yes[s['return_order_agrees_with_ds']]} | {yes[s['return_order_agrees_with_extended_ds']]} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    from unicve_sim.io import atomic_write_text

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--tasks", nargs="+", default=list(TASKS), help="tasks to rank drivers on")
    p.add_argument("--drivers", nargs="+", default=list(DRIVERS), help="drivers, best expected first")
    p.add_argument("--seeds", type=int, default=20, help="episodes per driver and task (seeds first..first+N-1)")
    p.add_argument("--first-seed", type=int, default=0, help="seed of the first episode")
    p.add_argument("--intention", choices=("ground_truth", "recognised"), default="ground_truth",
                   help="where r_h reads pedestrian intentions from")
    p.add_argument("--workers", type=int, default=2, help="processes (one task each at a time)")
    p.add_argument("--json", type=Path, required=True, help="per-episode rows and the summary")
    p.add_argument("--combine", type=Path, nargs="*", default=[],
                   help="earlier --json files whose episodes fill the tasks this run does not drive")
    p.add_argument("--md", type=Path, default=None, help="the tables in markdown")
    a = p.parse_args(argv)
    if a.seeds < 1 or a.workers < 1:
        p.error(f"--seeds and --workers must be >= 1, got {a.seeds} and {a.workers}")
    seeds = list(range(a.first_seed, a.first_seed + a.seeds))
    t0 = time.perf_counter()
    # the longest task first so the pool stays busy
    order = sorted(a.tasks, key=lambda t: t != "bus_route")
    with worker_pool(a.workers) as pool:
        futures = {t: pool.submit(run_task, t, tuple(a.drivers), seeds, a.intention) for t in order}
        rows = []
        for t in a.tasks:
            rows.extend(futures[t].result())
            print(f"{t}: done ({time.perf_counter() - t0:.0f} s)", flush=True)
    for path in a.combine:  # tasks driven again here replace the earlier rows
        rows.extend(r for r in json.loads(path.read_text())["episodes"] if r["task"] not in a.tasks)
    order = {t: i for i, t in enumerate(TASKS)}
    rows.sort(key=lambda r: (order.get(r["task"], len(order)), DRIVERS.index(r["driver"]) if r["driver"] in DRIVERS
                             else len(DRIVERS), r["seed"]))
    summary = summarise(rows)
    out = {"seeds": seeds, "intention": a.intention, "wall_s": time.perf_counter() - t0, "summary": summary,
           "episodes": rows}
    atomic_write_text(a.json, json.dumps(out, indent=1))
    md = markdown(summary, seeds, a.intention)
    if a.md is not None:
        atomic_write_text(a.md, md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
