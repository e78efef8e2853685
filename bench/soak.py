"""Soak: many consecutive episodes in one process, the way an overnight evaluation runs them.

``python -m bench.soak`` drives ``--episodes`` episodes of the short tasks (car_following,
crosswalk_yield, bus_stop_pickup, in turn) and ``--route-episodes`` of bus_route, spread evenly
through the run (the first one at the start, so its model's memory is in the baseline), with the
drivers in turn (expert, full_throttle). Every environment is compiled once, before the first
episode, and reseeded at every reset, as ``unicve-sim run --episodes N`` does.

Per episode it checks what a long run must not lose: no NaN in any observation or reward, MuJoCo's
warning counters (``data.warning``) still 0 at the episode's end, a finite physics state, an ending
status that is not ``running`` and metrics in their ranges (RC in [0, 100], penalty in (0, 1], DS =
RC x penalty). It records the resident memory (``VmRSS``) after each episode: the target is that RSS
after the first ``--warmup`` episodes grows by at most ``--max-rss-growth`` over the rest.

Progress goes, one JSON line an episode, to ``--log`` (appended as it runs, so a killed soak still
says how far it got); the summary to ``--json`` (written atomically, also every 50 episodes).
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import sys
import time
import traceback
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

SHORT_TASKS = ("car_following", "crosswalk_yield", "bus_stop_pickup")
ROUTE_TASK = "bus_route"
DRIVERS = ("expert", "full_throttle")
ENDED = ("completed", "timeout", "blocked", "deviated", "stopped")
SUMMARY_EVERY = 50


def rss_kb() -> int:
    """Resident memory of this process now (not the peak), from /proc."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise RuntimeError("no VmRSS line in /proc/self/status")


def schedule(episodes: int, route_episodes: int, tasks_: Sequence[str] = SHORT_TASKS,
             drivers: Sequence[str] = DRIVERS) -> list[tuple[str, str]]:
    """(task, driver) of every episode: short tasks in turn, route episodes spread evenly (one first),
    drivers alternating within each task so every task meets every driver."""
    if episodes < 0 or route_episodes < 0 or episodes + route_episodes == 0:
        raise ValueError(f"need episodes >= 0 and route_episodes >= 0, not both 0; got {episodes}, "
                         f"{route_episodes}")
    if not tasks_ and episodes:
        raise ValueError("no short tasks to run")
    if not drivers:
        raise ValueError("no drivers")
    total = episodes + route_episodes
    route_at = {int(k * total / route_episodes) for k in range(route_episodes)} if route_episodes else set()
    out: list[tuple[str, str]] = []
    n_short = n_route = 0
    for i in range(total):
        if i in route_at:
            out.append((ROUTE_TASK, drivers[n_route % len(drivers)]))
            n_route += 1
        else:
            t = tasks_[n_short % len(tasks_)]
            out.append((t, drivers[(n_short // len(tasks_)) % len(drivers)]))
            n_short += 1
    return out


@dataclass
class StepChecks:
    """Counts, over one episode, of the observations and rewards that are not finite."""

    steps: int = 0
    nan_obs: int = 0
    inf_obs: int = 0
    bad_reward: int = 0
    first_bad: str | None = None

    def check(self, ts) -> None:
        self.steps += 1
        for key, value in ts.observation.items():
            a = np.asarray(value)
            if a.dtype.kind != "f":
                continue
            if np.isnan(a).any():
                self.nan_obs += 1
                self.first_bad = self.first_bad or f"NaN in {key} at step {self.steps}"
            elif np.isinf(a).any():
                self.inf_obs += 1
                self.first_bad = self.first_bad or f"inf in {key} at step {self.steps}"
        if ts.reward is not None and not math.isfinite(float(ts.reward)):
            self.bad_reward += 1
            self.first_bad = self.first_bad or f"reward {ts.reward!r} at step {self.steps}"


class CheckedDriver:
    """A driver whose every input timestep (the reset's included) is checked before it acts."""

    def __init__(self, driver, checks: StepChecks):
        self.driver, self.checks = driver, checks

    def reset(self, env) -> None:
        self.driver.reset(env)

    def act(self, ts):
        if ts.first():  # later ones are checked after their step (run_episode's on_step)
            self.checks.check(ts)
        return self.driver.act(ts)


def metric_problems(result) -> list[str]:
    """What is out of range in an episode's result (empty: all in range)."""
    bad = []
    status = result.status.value
    if status not in ENDED:
        bad.append(f"status {status!r}")
    rc, p, ds = result.route_completion, result.infraction_penalty, result.driving_score
    for name, v, lo, hi in (("route_completion", rc, 0.0, 100.0), ("infraction_penalty", p, 0.0, 1.0),
                            ("driving_score", ds, 0.0, 100.0)):
        if not (math.isfinite(v) and lo <= v <= hi):
            bad.append(f"{name} {v!r} outside [{lo}, {hi}]")
    if math.isfinite(rc * p) and abs(ds - rc * p) > 1e-6 * max(1.0, rc):
        bad.append(f"driving_score {ds!r} != RC x penalty {rc * p!r}")
    if not math.isfinite(result.duration_s) or result.duration_s <= 0:
        bad.append(f"duration_s {result.duration_s!r}")
    return bad


def run_one(env, task: str, driver: str, seed: int, max_steps: int | None) -> dict[str, Any]:
    """One checked episode; an exception is recorded, not raised (the soak goes on)."""
    from agents.drivers import make_driver
    from unicve_sim.runner import run_episode

    checks = StepChecks()
    row: dict[str, Any] = {"task": task, "driver": driver, "seed": seed}
    t0 = time.perf_counter()
    try:
        run = run_episode(env, CheckedDriver(make_driver(driver), checks), seed=seed, max_steps=max_steps,
                          on_step=lambda ts, a: checks.check(ts))
        r = run.record.result
        data = env.physics.data
        warnings = {name: int(n) for name, n in zip(_warning_names(), data.warning.number) if n}
        finite = bool(np.isfinite(data.qpos).all() and np.isfinite(data.qvel).all()
                      and np.isfinite(data.qacc).all())
        problems = metric_problems(r)
        row.update(status=r.status.value, steps=run.steps, sim_s=r.duration_s, rc=r.route_completion,
                   ds=r.driving_score, infractions=int(sum(r.infractions.values())), warnings=warnings,
                   state_finite=finite, metric_problems=problems, error=None)
    except Exception as e:  # noqa: BLE001 - a soak reports every failure and continues
        row.update(status="error", steps=checks.steps, warnings={}, state_finite=None, metric_problems=[],
                   error=f"{type(e).__name__}: {e}", traceback=traceback.format_exc(limit=8))
    row.update(nan_obs=checks.nan_obs, inf_obs=checks.inf_obs, bad_reward=checks.bad_reward,
               first_bad=checks.first_bad, wall_s=time.perf_counter() - t0)
    row["ok"] = (row["error"] is None and not row["warnings"] and row["state_finite"] and not row["metric_problems"]
                 and checks.nan_obs == 0 and checks.bad_reward == 0)
    return row


def _warning_names() -> list[str]:
    import mujoco

    return [k for k in mujoco.mjtWarning.__members__ if k != "mjNWARNING"]


def summarize(rows: list[dict], rss: list[int], warmup: int, wall_s: float, config: dict) -> dict[str, Any]:
    """The soak's figures: episodes, failures by kind, RSS at the baseline and the end, wall time."""
    from bench.harness import target

    n = len(rows)
    base_i = min(warmup, n) - 1
    rss_base = rss[base_i] if n else 0
    rss_end = rss[-1] if n else 0
    after = rss[base_i:] if n else []
    growth = (rss_end - rss_base) / rss_base if rss_base else 0.0
    peak_growth = (max(after) - rss_base) / rss_base if rss_base and after else 0.0
    slope = float(np.polyfit(np.arange(len(after)), after, 1)[0]) if len(after) >= 3 else 0.0
    warnings: dict[str, int] = {}
    for r in rows:
        for k, v in r["warnings"].items():
            warnings[k] = warnings.get(k, 0) + v
    by = {}
    for r in rows:
        key = f"{r['task']}/{r['driver']}"
        b = by.setdefault(key, {"episodes": 0, "statuses": {}, "wall_s": 0.0, "sim_s": 0.0})
        b["episodes"] += 1
        b["statuses"][r["status"]] = b["statuses"].get(r["status"], 0) + 1
        b["wall_s"] += r["wall_s"]
        b["sim_s"] += r.get("sim_s") or 0.0
    failures = [r for r in rows if not r["ok"]]
    out = {"config": config, "episodes": n, "failed_episodes": len(failures),
           "errors": sum(r["error"] is not None for r in rows),
           "nan_observations": sum(r["nan_obs"] for r in rows),
           "inf_observations": sum(r["inf_obs"] for r in rows),
           "bad_rewards": sum(r["bad_reward"] for r in rows),
           "mujoco_warnings": warnings, "nonfinite_states": sum(r["state_finite"] is False for r in rows),
           "metric_problems": sum(bool(r["metric_problems"]) for r in rows),
           "steps": sum(r["steps"] for r in rows), "sim_s": sum(r.get("sim_s") or 0.0 for r in rows),
           "wall_s": wall_s, "rss_kb": {"after_first": rss[0] if n else 0, "baseline": rss_base,
                                         "baseline_episode": base_i + 1, "end": rss_end,
                                         "max_after_baseline": max(after) if after else 0,
                                         "growth": growth, "peak_growth": peak_growth,
                                         "slope_kb_per_episode": slope},
           "by_task_driver": by, "failures": failures[:50]}
    max_growth = config["max_rss_growth"]
    out["targets"] = [target("RSS growth after the warm-up episodes (fraction)", growth, "<=", max_growth),
                      target("episodes that failed a check", float(len(failures)), "<=", 0.0),
                      target("MuJoCo warnings", float(sum(warnings.values())), "<=", 0.0),
                      target("NaN observations", float(out["nan_observations"]), "<=", 0.0)]
    out["passed"] = all(t["met"] for t in out["targets"])
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m bench.soak", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=1000,
                   help="episodes of the short tasks (default: %(default)s)")
    p.add_argument("--route-episodes", type=int, default=20,
                   help="episodes of bus_route, spread through the run (default: %(default)s)")
    p.add_argument("--tasks", nargs="+", default=list(SHORT_TASKS), metavar="TASK",
                   help=f"the short tasks, in turn (default: {' '.join(SHORT_TASKS)})")
    p.add_argument("--drivers", nargs="+", default=list(DRIVERS), metavar="DRIVER",
                   help=f"the drivers, in turn (default: {' '.join(DRIVERS)})")
    p.add_argument("--seed", type=int, default=0, help="episode k is seeded SEED + k (default: %(default)s)")
    p.add_argument("--max-steps", type=int, default=None,
                   help="cut every episode after this many control steps, for a short soak (default: none)")
    p.add_argument("--warmup", type=int, default=20,
                   help="episodes before the RSS baseline is taken (default: %(default)s)")
    p.add_argument("--max-rss-growth", type=float, default=0.05,
                   help="the RSS growth allowed after the warm-up, a fraction (default: %(default)s)")
    p.add_argument("--log", metavar="PATH", help="append one JSON line per episode here (default: none)")
    p.add_argument("--json", metavar="PATH", help="write the summary here (default: print only)")
    p.add_argument("--quick", action="store_true",
                   help="a short smoke soak: 12 short episodes of 60 steps and 1 route episode of 60 steps")
    p.add_argument("--quiet", action="store_true", help="no line per episode on stdout")
    p.add_argument("--summarize", metavar="LOG",
                   help="summarise the episodes of an earlier soak's --log (one still running or killed) and exit")
    return p


def summarize_log(path: str, warmup: int, max_rss_growth: float) -> dict[str, Any]:
    """The summary of the episodes a soak's progress log holds, in the order they ran."""
    lines = [ln for ln in Path(path).read_text(encoding="utf-8").splitlines() if ln.strip()]
    rows = []
    for i, ln in enumerate(lines, 1):
        try:
            rows.append(json.loads(ln))
        except json.JSONDecodeError:
            if i < len(lines):  # only the last line may be cut short, by a kill mid-write
                raise ValueError(f"soak log {path} line {i} is not JSON") from None
    if not rows:
        raise ValueError(f"soak log {path} holds no episodes")
    wall = rows[-1]["t_s"]
    return summarize(rows, [r["rss_kb"] for r in rows], warmup, wall,
                     {"log": path, "warmup": warmup, "max_rss_growth": max_rss_growth})


def _check_args(p: argparse.ArgumentParser, a) -> None:
    import tasks
    from agents.drivers.base import driver_names

    if a.quick:
        a.episodes, a.route_episodes, a.max_steps, a.warmup = 12, 1, 60, 4
    for name, v, lo in (("--episodes", a.episodes, 0), ("--route-episodes", a.route_episodes, 0),
                        ("--seed", a.seed, 0), ("--warmup", a.warmup, 1)):
        if v < lo:
            p.error(f"{name} must be >= {lo}, got {v}")
    if a.episodes + a.route_episodes == 0:
        p.error("--episodes and --route-episodes are both 0: nothing to run")
    if a.max_steps is not None and a.max_steps < 1:
        p.error(f"--max-steps must be >= 1, got {a.max_steps}")
    if not (math.isfinite(a.max_rss_growth) and a.max_rss_growth >= 0):
        p.error(f"--max-rss-growth must be a finite fraction >= 0, got {a.max_rss_growth}")
    for t in a.tasks:
        if t not in tasks.names():
            p.error(f"unknown task {t!r}; valid tasks: {', '.join(tasks.names())}")
    for d in a.drivers:
        if d not in driver_names():
            p.error(f"unknown driver {d!r}; valid drivers: {', '.join(driver_names())}")


def main(argv: Sequence[str] | None = None) -> int:
    from bench.harness import machine_info, single_thread_env
    from unicve_sim.io import atomic_write_json

    p = build_parser()
    a = p.parse_args(argv)
    if a.summarize:
        try:
            out = summarize_log(a.summarize, a.warmup, a.max_rss_growth)
        except (OSError, ValueError) as e:
            p.error(str(e))
        _report(out)
        if a.json:
            atomic_write_json(a.json, out)
            print(f"wrote {a.json}")
        return 0 if out["passed"] else 1
    _check_args(p, a)
    single_thread_env()
    import tasks

    plan = schedule(a.episodes, a.route_episodes, a.tasks, a.drivers)
    config = {"episodes": a.episodes, "route_episodes": a.route_episodes, "tasks": a.tasks, "drivers": a.drivers,
              "seed": a.seed, "max_steps": a.max_steps, "warmup": a.warmup, "max_rss_growth": a.max_rss_growth,
              "machine": machine_info(), "pid": os.getpid(), "nice": os.nice(0),
              "command": "python -m bench.soak " + " ".join(sys.argv[1:] if argv is None else argv)}
    t_start = time.perf_counter()
    rss_before_load = rss_kb()
    envs = {t: tasks.load(t, seed=a.seed) for t in dict.fromkeys(t for t, _ in plan)}
    config.update(load_s=time.perf_counter() - t_start, rss_kb_before_load=rss_before_load,
                  rss_kb_after_load=rss_kb())
    log = open(a.log, "a", buffering=1) if a.log else None  # noqa: SIM115 - kept open for the whole run
    rows: list[dict] = []
    rss: list[int] = []
    out: dict = {}
    try:
        for i, (task, driver) in enumerate(plan):
            row = run_one(envs[task], task, driver, a.seed + i, a.max_steps)
            gc.collect()
            rss.append(rss_kb())
            row.update(episode=i, rss_kb=rss[-1], t_s=time.perf_counter() - t_start)
            rows.append(row)
            if log is not None:
                log.write(json.dumps({k: v for k, v in row.items() if k != "traceback"}) + "\n")
            if not a.quiet:
                flag = "" if row["ok"] else f"  FAILED: {row['error'] or row['first_bad'] or row['warnings'] or row['metric_problems']}"
                print(f"{i + 1:5d}/{len(plan)} {task:16s} {driver:14s} seed {a.seed + i:5d} {row['status']:9s} "
                      f"{row['steps']:5d} steps {row['wall_s']:6.2f} s RSS {rss[-1] / 1024:7.1f} MiB{flag}",
                      flush=True)
            if a.json and (i + 1) % SUMMARY_EVERY == 0:
                atomic_write_json(a.json, {**summarize(rows, rss, a.warmup, time.perf_counter() - t_start, config),
                                           "complete": False})
        out = summarize(rows, rss, a.warmup, time.perf_counter() - t_start, config)
        out["complete"] = True
    finally:
        if log is not None:
            log.close()
    _report(out)
    if a.json:
        atomic_write_json(a.json, out)
        print(f"wrote {a.json}")
    return 0 if out["passed"] else 1


def _report(out: dict) -> None:
    from bench.harness import markdown_table

    print(markdown_table(out["targets"], ["target", "measured", "bar", "met"]))
    m = out["rss_kb"]
    print(f"{out['episodes']} episodes ({out['steps']} steps, {out['sim_s']:.0f} s simulated) in "
          f"{out['wall_s']:.0f} s wall; RSS {m['baseline'] / 1024:.1f} MiB after episode {m['baseline_episode']}, "
          f"{m['end'] / 1024:.1f} MiB at the end ({100 * m['growth']:+.2f} %); failed episodes "
          f"{out['failed_episodes']}, MuJoCo warnings {sum(out['mujoco_warnings'].values())}, NaN observations "
          f"{out['nan_observations']}")


if __name__ == "__main__":
    sys.exit(main())
