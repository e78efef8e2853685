"""Drivers on held-out seeds of the five scenario tasks and bus_route: the table of the paper's Fig. 6(c).

    python -m agents.scripts.evaluate --driver dagger=policy:runs/s0/policy.pt,policy:runs/s1/policy.pt \\
        --driver expert --tasks scenarios bus_route --episodes 20 --route-episodes 10 --out out/eval \\
        --md docs/learning/eval.md

``--driver NAME=SPEC[,SPEC...]`` names a row; several specs are one policy's training seeds, and the row
gives the mean over them of each one's mean over the episodes, with the spread over the training seeds
(one spec: the spread over the episodes). A spec is anything ``--driver`` takes elsewhere: a registered
driver, ``policy:PATH`` or ``policy+SOURCE:PATH`` (pedestrian intentions from SOURCE). Episodes run under
the learning tables' rules (``learning_experiments.evaluate_policy``: collisions do not end a route, 60 s
standing with no red light ahead does), seeded ``--seed`` + k, by default the test seeds that no training
or validation run draws from. Each (spec, task) runs in its own worker process and is cached under
``--out``, so a rerun only drives what is missing.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from agents.scripts.config import TEST_SEED_BASE
from agents.scripts.learning_experiments import SCENARIO_EVENTS, evaluate_policy
from agents.worker_pool import worker_pool

#: the paper's five interaction scenarios, one task each, in the route's order
SCENARIO_TASKS = ("unprotected_left_turn", "bus_stop_pickup", "narrow_road_encounter", "crosswalk_yield",
                  "overtake_lane_change")
ROUTE_TASK = "bus_route"
COLUMNS = ("driver", "task", "training seeds", "episodes", "RC", "DS", "extended DS", "collisions / episode",
           "completed", "pickups / requests", "yields kept / required")


@dataclass(frozen=True)
class DriverRow:
    """A table row: its name and the driver specs whose results it averages (a policy's training seeds)."""

    name: str
    specs: tuple[str, ...]

    @classmethod
    def parse(cls, text: str) -> DriverRow:
        """``NAME=SPEC[,SPEC...]`` or a bare ``SPEC`` (its own name); a ValueError names what is wrong."""
        from agents.data.collect import check_driver_spec

        name, sep, rest = text.partition("=")
        if not sep:
            name, rest = text, text
        specs = tuple(s for s in rest.split(",") if s)
        if not name or not specs:
            raise ValueError(f"--driver {text!r}: expected NAME=SPEC[,SPEC...] or SPEC")
        for s in specs:
            check_driver_spec(s, f"--driver {name}:")
        return cls(name, specs)


def expand_tasks(names: Sequence[str]) -> list[str]:
    """Task names, ``scenarios`` standing for the five scenario tasks; unknown names are a ValueError."""
    import tasks

    out: list[str] = []
    for n in names:
        for t in (SCENARIO_TASKS if n == "scenarios" else (n,)):
            if t not in tasks.names():
                raise ValueError(f"unknown task {t!r}; valid: scenarios, {', '.join(tasks.names())}")
            if t not in out:
                out.append(t)
    return out


def _cache_path(out: Path, row: DriverRow, k: int, task: str) -> Path:
    return out / row.name / f"spec{k}" / f"{task}.json"


def _job(spec: str, task: str, seeds: list[int], cache: str) -> list[dict[str, Any]]:
    import torch

    torch.set_num_threads(1)
    Path(cache).parent.mkdir(parents=True, exist_ok=True)
    return evaluate_policy(spec, task, seeds, Path(cache))


def episode_means(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """One spec's episodes on one task: means, and the pedestrian scenarios' counts summed."""
    out: dict[str, Any] = {k: float(np.mean([r[k] for r in rows])) for k in
                           ("route_completion", "driving_score", "extended_driving_score", "collisions")}
    out["completed"] = float(np.mean([r["completed"] for r in rows]))
    counts: dict[str, float | None] = {}
    for name, keys in SCENARIO_EVENTS.items():
        for key in keys:
            vals = [(r.get("scenarios") or {}).get(name, {}).get(key) for r in rows]
            seen = [v for v in vals if v is not None]
            counts[f"{name}.{key}"] = float(sum(seen)) if seen else None
    # a yield kept: an episode that required one and failed none
    kept = [not sc["yield_failures"] for r in rows if (sc := (r.get("scenarios") or {}).get("crosswalk"))
            and sc.get("yield_required")]
    counts["crosswalk.yields_kept"] = float(sum(kept)) if kept else None
    out["counts"] = counts
    out["statuses"] = {s: sum(r["status"] == s for r in rows) for s in sorted({r["status"] for r in rows})}
    return out


def summarise(row: DriverRow, task: str, per_spec: list[list[dict[str, Any]]]) -> dict[str, Any]:
    """The row's cell for ``task``: the mean over its specs of each spec's episode means; the spread is
    over the specs when there are several, else over the episodes."""
    means = [episode_means(r) for r in per_spec]
    res: dict[str, Any] = {"driver": row.name, "task": task, "specs": list(row.specs),
                           "episodes": len(per_spec[0]), "per_spec": means}
    for k in ("route_completion", "driving_score", "extended_driving_score", "collisions", "completed"):
        vals = [m[k] for m in means] if len(means) > 1 else [float(r[k]) for r in per_spec[0]]
        res[k] = float(np.mean(vals))
        res[f"{k}_std"] = float(np.std(vals))
    res["spread_over"] = "training seeds" if len(means) > 1 else "episodes"
    totals: dict[str, float | None] = {}
    for key in means[0]["counts"]:
        vals = [m["counts"][key] for m in means]
        totals[key] = None if any(v is None for v in vals) else float(sum(vals))
    res["counts"] = totals
    return res


def _ratio(counts: dict[str, float | None], num: str, den: str) -> str:
    n, d = counts.get(num), counts.get(den)
    return "-" if n is None or d is None or d == 0 else f"{int(n)} / {int(d)}"


def markdown(cells: list[dict[str, Any]], command: str) -> str:
    legend = ("Rules of the learning tables: collisions do not end an episode, 60 s standing with no red light "
              "ahead ends it as blocked. Mean (spread): the spread is over the training seeds for a learned "
              "policy with several, else over the episodes. Pickups and yields are summed over every episode "
              "of every training seed; a yield is kept when an episode that required one had no yield "
              "failure.")
    lines = ["# Drivers on held-out seeds: the five scenario tasks and bus_route", "",
             f"Made by `{command}`.", "", legend, "",
             "| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    def ms(c: dict[str, Any], k: str, digits: int = 1, scale: float = 1.0) -> str:
        return f"{scale * c[k]:.{digits}f} ({scale * c[k + '_std']:.{digits}f})"

    for c in cells:
        lines.append("| " + " | ".join([
            c["driver"], c["task"], str(len(c["specs"])), str(c["episodes"]), ms(c, "route_completion"),
            ms(c, "driving_score"), ms(c, "extended_driving_score"), ms(c, "collisions", 2),
            ms(c, "completed", 0, 100.0) + " %",
            _ratio(c["counts"], "bus_stop.pickups", "bus_stop.requests"),
            _ratio(c["counts"], "crosswalk.yields_kept", "crosswalk.yield_required")]) + " |")
    return "\n".join(lines) + "\n"


def run(rows: Sequence[DriverRow], task_names: Sequence[str], episodes: int, route_episodes: int, seed: int,
        out: Path, workers: int = 1) -> list[dict[str, Any]]:
    """Drive every (row, spec, task) not cached under ``out`` (one worker process each) and summarise."""
    if episodes < 1 or route_episodes < 1:
        raise ValueError(f"episodes and route_episodes must be >= 1, got {episodes!r} and {route_episodes!r}")
    names = [r.name for r in rows]
    if len(set(names)) < len(names):
        raise ValueError(f"two --driver rows share a name: {names}")
    jobs = {}
    for row in rows:
        for task in task_names:
            n = route_episodes if task == ROUTE_TASK else episodes
            seeds = [seed + k for k in range(n)]
            for k, spec in enumerate(row.specs):
                jobs[(row.name, k, task)] = (spec, task, seeds, str(_cache_path(out, row, k, task)))
    with worker_pool(workers, max_tasks_per_child=1) as pool:  # a fresh process per job: no memory carried over
        futures = {key: pool.submit(_job, *args) for key, args in jobs.items()}
        done = {key: f.result() for key, f in futures.items()}
    return [summarise(row, task, [done[(row.name, k, task)] for k in range(len(row.specs))])
            for row in rows for task in task_names]


def main(argv: Sequence[str] | None = None) -> int:
    from unicve_sim.io import atomic_write_json, atomic_write_text

    p = argparse.ArgumentParser(prog="unicve-sim evaluate", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--driver", action="append", required=True,
                   help="NAME=SPEC[,SPEC...] (several specs: a policy's training seeds) or SPEC; repeatable")
    p.add_argument("--tasks", nargs="+", default=["scenarios", ROUTE_TASK],
                   help="task names; 'scenarios' stands for the five scenario tasks")
    p.add_argument("--episodes", type=int, default=20, help="episodes per scenario task")
    p.add_argument("--route-episodes", type=int, default=10, help="episodes of bus_route")
    p.add_argument("--seed", type=int, default=TEST_SEED_BASE, help="episode k is seeded SEED + k")
    p.add_argument("--out", type=Path, required=True, help="per-episode results (a rerun drives only what is missing)")
    p.add_argument("--json", type=Path, default=None, help="write the summary here")
    p.add_argument("--md", type=Path, default=None, help="write the table here")
    p.add_argument("--workers", type=int, default=1, help="worker processes")
    a = p.parse_args(argv)
    rows = [DriverRow.parse(t) for t in a.driver]
    cells = run(rows, expand_tasks(a.tasks), a.episodes, a.route_episodes, a.seed, a.out, a.workers)
    command = "python -m agents.scripts.evaluate " + " ".join(sys.argv[1:] if argv is None else argv)
    md = markdown(cells, command)
    print(md)
    if a.json:
        atomic_write_json(a.json, {"command": command, "cells": cells})
    if a.md:
        atomic_write_text(a.md, md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


__all__ = ["SCENARIO_TASKS", "DriverRow", "episode_means", "expand_tasks", "markdown", "run", "summarise"]
