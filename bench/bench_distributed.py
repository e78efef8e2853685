"""Collection on Ray against the local backend: frames/s on bus_route (state observations), and what the
per-batch policy weight sync costs.

Rows, every one a torchrl collector fed by the observation-only ``pure_pursuit`` driver (the same frames
``bench/bench_rl.py`` times), batches of ``--frames-per-batch`` frames, one warm-up batch before the clock:

* ``local, 1 env`` and ``local, ParallelEnv(2)``: ``Collector`` over ``make_env`` / ``parallel_env(2)``,
  what ``unicve-sim train --workers 1|2`` collects with;
* ``Ray, 1 worker`` and ``Ray, 2 workers``: torchrl's Ray collector as ``--backend ray`` builds it
  (:func:`agents.scripts.ray_backend.make_ray_collector`, sync batches, one environment a worker) on a
  local cluster bound to 127.0.0.1.

The rows are interleaved: each of ``--rounds`` rounds runs every row once (the order rotated a round), so
a shared machine's load falls on all of them alike; the table gives each row's median over rounds and
the ratios against ``ParallelEnv(2)``. Worker start-up (the Ray actor importing the stack and building
its simulator, up to the first batch) is timed apart, and so is each Ray worker's resident memory.

Learner and weight sync: a SAC ``Trainer`` (``TrainConfig()`` networks, its replay buffer) fed by a Ray
collector of 1 and of 2 workers; after each of ``--syncs`` batches, ``--updates`` learner updates and then
``update_policy_weights_()`` are timed, against the batch's own collection time.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path
from typing import Any

from bench.harness import machine_info, markdown_table, single_thread_env

ROWS = ("local, 1 env", "local, ParallelEnv(2)", "Ray, 1 worker", "Ray, 2 workers")
BASELINE = "local, ParallelEnv(2)"


def _worker_rss_mib() -> list[float]:
    """Resident memory of every Ray collector worker on this machine (MiB)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            if not (d / "cmdline").read_bytes().startswith(b"ray::Collector"):
                continue
            for line in (d / "status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    out.append(int(line.split()[1]) / 1024)
        except OSError:
            continue
    return out


def _collector(row: str, task: str, seed: int, frames_per_batch: int, total: int, policy=None):
    """(collector, env to close or None) for a row; ``policy`` None: pure_pursuit."""
    from torchrl.collectors import Collector

    from agents.rl.envs import ObservationDriverPolicy, make_env, parallel_env
    from agents.scripts.ray_backend import make_ray_collector

    kwargs = {"task": task, "sensors": ()}
    if row.startswith("Ray"):
        workers = 1 if row == "Ray, 1 worker" else 2
        pol = policy if policy is not None else ObservationDriverPolicy("pure_pursuit", 1)
        return make_ray_collector(kwargs, pol, workers, frames_per_batch, total, 0, seed), None
    workers = 2 if row == BASELINE else 1
    env = parallel_env(workers, **kwargs) if workers > 1 else make_env(**kwargs)
    env.set_seed(seed)
    pol = policy if policy is not None else ObservationDriverPolicy("pure_pursuit", workers)
    return Collector(env, policy=pol, frames_per_batch=frames_per_batch, total_frames=total), env


def _rate(row: str, task: str, frames: int, seed: int, frames_per_batch: int) -> dict[str, Any]:
    t0 = time.perf_counter()
    collector, env = _collector(row, task, seed, frames_per_batch, frames + frames_per_batch)
    try:
        it = iter(collector)
        next(it)  # warm-up batch: worker start-up and the first reset
        start_s = time.perf_counter() - t0
        rss = _worker_rss_mib() if row.startswith("Ray") else []
        t1 = time.perf_counter()
        got = 0
        for td in it:
            got += td.numel()
        dt = time.perf_counter() - t1
    finally:
        collector.shutdown()
        if env is not None and not env.is_closed:
            env.close()
    return {"row": row, "frames": got, "wall_s": dt, "frames_per_s": got / dt, "start_s": start_s,
            "worker_rss_mib": rss}


def _learner_and_sync(workers: int, task: str, seed: int, frames_per_batch: int, batches: int,
                      updates: int) -> dict[str, Any]:
    """A SAC trainer (``TrainConfig()`` networks) fed by a Ray collector of ``workers`` workers: after each
    of ``batches`` batches, ``updates`` learner updates on the replay buffer, then
    ``update_policy_weights_()``; the seconds of each part."""
    import tempfile

    from agents.scripts.config import TrainConfig
    from agents.scripts.train import Trainer

    cfg = TrainConfig(task=task, algo="sac", batch_size=256)
    with tempfile.TemporaryDirectory() as tmp:
        tr = Trainer(cfg, Path(tmp), progress=False)
        n_params = sum(p.numel() for p in tr.actor.parameters())
        collector, _env = _collector(f"Ray, {workers} worker{'s' if workers > 1 else ''}", task, seed,
                                     frames_per_batch, frames_per_batch * (batches + 2), policy=tr.actor)
        sync_s, batch_s, update_s = [], [], []
        try:
            it = iter(collector)
            tr.rb.extend(next(it).reshape(-1))
            tr.rb.extend(next(it).reshape(-1))  # two batches: more frames than one replay sample
            for _ in range(batches):
                t0 = time.perf_counter()
                data = next(it)
                batch_s.append(time.perf_counter() - t0)
                tr.rb.extend(data.reshape(-1))
                t1 = time.perf_counter()
                for _ in range(updates):
                    tr._update()
                update_s.append((time.perf_counter() - t1) / updates)
                t2 = time.perf_counter()
                collector.update_policy_weights_()
                sync_s.append(time.perf_counter() - t2)
        finally:
            collector.shutdown()
    med_sync, med_batch = statistics.median(sync_s), statistics.median(batch_s)
    return {"workers": workers, "actor_parameters": n_params, "actor_bytes": 4 * n_params, "batches": batches,
            "sync_s_median": med_sync, "sync_s_max": max(sync_s), "batch_s_median": med_batch,
            "sync_fraction_of_batch": med_sync / med_batch, "updates_per_batch_timed": updates,
            "update_s_median": statistics.median(update_s), "replay_batch_size": cfg.batch_size,
            "sync_s": sync_s, "update_s": update_s}


def main(argv: list[str] | None = None) -> int:
    from unicve_sim.io import atomic_write_json

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", default=None, help="where to write the JSON results")
    ap.add_argument("--task", default="bus_route", help="task to measure")
    ap.add_argument("--frames", type=int, default=1200, help="timed frames per row and round")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds (every row once a round)")
    ap.add_argument("--frames-per-batch", type=int, default=200, help="collector batch (split between Ray workers)")
    ap.add_argument("--syncs", type=int, default=12, help="timed batches (updates + weight sync) per worker count")
    ap.add_argument("--updates", type=int, default=20, help="learner updates timed after each of those batches")
    ap.add_argument("--seed", type=int, default=0, help="seed of every row's first episode")
    ap.add_argument("--quick", action="store_true", help="a smoke run: 200 frames, 1 round, 3 syncs, 3 updates")
    a = ap.parse_args(argv)
    frames, rounds, syncs, updates = (200, 1, 3, 3) if a.quick else (a.frames, a.rounds, a.syncs, a.updates)
    for name, v in (("--frames", frames), ("--rounds", rounds), ("--syncs", syncs), ("--updates", updates),
                    ("--frames-per-batch", a.frames_per_batch)):
        if v < 1:
            ap.error(f"{name} must be >= 1, got {v}")
    if a.frames_per_batch % 2:
        ap.error(f"--frames-per-batch must split between 2 Ray workers, got {a.frames_per_batch}")
    single_thread_env()
    if hasattr(os, "sched_setaffinity"):  # two workers need two cores
        os.sched_setaffinity(0, range(os.cpu_count() or 1))
    from agents.scripts.ray_backend import ray_runtime

    load_start = list(os.getloadavg())
    runs: list[dict[str, Any]] = []
    with ray_runtime(None, 2) as cluster:
        sync = [_learner_and_sync(w, a.task, a.seed, a.frames_per_batch, syncs, updates) for w in (1, 2)]
        for s in sync:
            print(f"{s['workers']} worker(s): weight sync {1e3 * s['sync_s_median']:.1f} ms a batch, "
                  f"update {1e3 * s['update_s_median']:.1f} ms", flush=True)
        for r in range(rounds):
            order = ROWS[r % len(ROWS):] + ROWS[: r % len(ROWS)]
            for row in order:
                res = _rate(row, a.task, frames, a.seed, a.frames_per_batch)
                runs.append({"round": r, **res})
                print(f"round {r} {row}: {res['frames_per_s']:.1f} frames/s (start {res['start_s']:.1f} s)",
                      flush=True)
    by_row = {row: [x for x in runs if x["row"] == row] for row in ROWS}
    base = statistics.median(x["frames_per_s"] for x in by_row[BASELINE])
    rows = []
    for row, xs in by_row.items():
        fps = [x["frames_per_s"] for x in xs]
        rss = [m for x in xs for m in x["worker_rss_mib"]]
        rows.append({"row": row, "frames_per_s_median": statistics.median(fps), "frames_per_s_min": min(fps),
                     "frames_per_s_max": max(fps), "vs_parallel_env_2": statistics.median(fps) / base,
                     "start_s_median": statistics.median(x["start_s"] for x in xs),
                     "worker_rss_mib_median": statistics.median(rss) if rss else None})
    out = {"machine": machine_info(), "task": a.task, "observations": "state", "frames": frames, "rounds": rounds,
           "frames_per_batch": a.frames_per_batch, "seed": a.seed, "cluster": cluster,
           "load_average": {"start": load_start, "end": list(os.getloadavg())}, "rows": rows, "runs": runs,
           "weight_sync": [{k: v for k, v in s.items() if k not in ("sync_s", "update_s")} for s in sync],
           "weight_sync_samples": {s["workers"]: s["sync_s"] for s in sync},
           "update_samples": {s["workers"]: s["update_s"] for s in sync}}
    print(markdown_table(rows, ["row", "frames_per_s_median", "frames_per_s_min", "frames_per_s_max",
                                "vs_parallel_env_2", "start_s_median", "worker_rss_mib_median"]))
    print(markdown_table(out["weight_sync"], ["workers", "actor_parameters", "sync_s_median", "sync_s_max",
                                              "batch_s_median", "sync_fraction_of_batch", "update_s_median"]))
    if a.json:
        atomic_write_json(a.json, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
