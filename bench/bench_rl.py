"""Learning throughput: torchrl frames per second on bus_route, one environment and ``ParallelEnv(2)``.

Every row drives with the observation-only ``pure_pursuit`` driver (it runs inside collectors), over
``--frames`` frames from a seeded reset with episodes ending and restarting as the training episode rules
say; so the rows cover what a training run of that length sees, not a chosen stretch:

* ``dm_env``: ``tasks.load`` stepped directly (no reward, no torchrl), configured as the RL environment
  configures it (interaction profiles off): the bar for the wrapper; the row with the profiles on (what
  ``unicve-sim run`` steps) is beside it;
* ``torchrl, reward w/o reference``: ``UnicveEnv.rollout`` with the unified reward minus r_l; both rows
  reset once before their timing starts and time the resets of the episodes that end inside it;
* ``paired``: the wrapper's own cost against ``dm_env`` (target <= 10 %), measured with the two side by
  side in one process on the same seed and driver, taking turns every ``--chunk`` frames
  (``step_and_maybe_reset``, what the rollout and the collectors call), so that the machine's drift falls
  on both alike; the two rows above are timed apart, and their ratio drifts by more than the 10 %;
* ``torchrl, full reward``: with r_l's expert reference planner (its cost, separately);
* ``Collector, 1 env`` and ``Collector, ParallelEnv(2)``: frames/s into a torchrl ``Collector`` (target:
  the pair >= 1.7x one env on two cores); the same with the BEV on. ``ParallelEnv(2)`` is
  ``agents.rl.envs.parallel_env`` (its parent sleeps between polls); torchrl's own, whose parent
  spin-polls the workers, is the row beside it;
* ``driver in the env(s)``: the same pair of rows with the driver computed inside each environment's
  process (``make_env(driver_action="pure_pursuit")``, the policy copies its action): the parent's serial
  work between two steps is then the collector's own, as with a batched policy network, where the rows
  above pay ~1 ms of Python driver a frame in the parent, serially, for every environment;
* ``MultiAsyncCollector, 2 workers``: two one-environment collectors in their own processes, torchrl's
  asynchronous collection: neither waits for the other between steps (in a ``ParallelEnv`` every step
  waits for the slower worker).

Runs unpinned (two workers need two cores); on a shared machine the ratios are the robust numbers.
"""

from __future__ import annotations

import argparse
import os
import time
from typing import Any

import numpy as np

from bench.harness import machine_info, markdown_table, single_thread_env, target


def _dm_env_rate(task: str, frames: int, seed: int, sensors: tuple[str, ...], **options: Any) -> dict[str, Any]:
    import tasks
    from agents.drivers import make_driver

    env = tasks.load(task, seed=seed, sensors=sensors, **options)
    drv = make_driver("pure_pursuit")
    ts = env.reset(seed=seed)
    drv.reset(env)
    t0 = time.perf_counter()
    _drive_dm_env(env, drv, ts, frames)
    dt = time.perf_counter() - t0
    env.close()
    return {"frames": frames, "wall_s": dt, "frames_per_s": frames / dt}


def _drive_dm_env(env, drv, ts, frames: int):
    """``frames`` steps of ``drv`` on the dm_env from timestep ``ts``, a new episode wherever one ends;
    the last timestep."""
    for _ in range(frames):
        ts = env.step(drv.act(ts))
        if ts.last():
            ts = env.reset()
            drv.reset(env)
    return ts


def _rollout_rate(task: str, frames: int, seed: int, sensors: tuple[str, ...], reference: bool) -> dict[str, Any]:
    from agents.rl.envs import ObservationDriverPolicy, make_env
    from agents.rl.reward import RewardConfig

    reward = RewardConfig() if reference else RewardConfig().without("r_l")
    env = make_env(task, seed=seed, sensors=sensors, reward=reward)
    policy = ObservationDriverPolicy("pure_pursuit", 1)
    env.set_seed(seed)
    first = env.reset()  # outside the timing, as the dm_env row's first reset
    t0 = time.perf_counter()
    td = env.rollout(frames, policy=policy, break_when_any_done=False, auto_reset=False, tensordict=first)
    dt = time.perf_counter() - t0
    episodes = int(td["next", "done"].sum())
    env.close()
    return {"frames": int(td.shape[0]), "wall_s": dt, "frames_per_s": td.shape[0] / dt, "episodes_ended": episodes}


def _paired_overhead(task: str, frames: int, seed: int, chunk: int) -> dict[str, Any]:
    """The dm_env and the torchrl environment (reward minus r_l) stepped in turns, ``chunk`` frames each,
    from the same seeded reset with the same driver; each one's own wall time summed."""
    import tasks
    from agents.drivers import make_driver
    from agents.rl.envs import ObservationDriverPolicy, make_env
    from agents.rl.reward import RewardConfig

    dm = tasks.load(task, seed=seed, record_profiles=False)
    drv = make_driver("pure_pursuit")
    ts = dm.reset(seed=seed)
    drv.reset(dm)
    env = make_env(task, seed=seed, reward=RewardConfig().without("r_l"))
    policy = ObservationDriverPolicy("pure_pursuit", 1)
    env.set_seed(seed)
    td = env.reset()
    t_dm = t_rl = 0.0
    done = 0
    chunks_dm, chunks_rl = [], []
    while done < frames:
        n = min(chunk, frames - done)
        t0 = time.perf_counter()
        ts = _drive_dm_env(dm, drv, ts, n)
        t1 = time.perf_counter()
        for _ in range(n):
            _, td = env.step_and_maybe_reset(policy(td))
        t2 = time.perf_counter()
        t_dm, t_rl, done = t_dm + (t1 - t0), t_rl + (t2 - t1), done + n
        chunks_dm.append(t1 - t0)
        chunks_rl.append(t2 - t1)
    dm.close()
    env.close()
    ratio = np.array(chunks_rl) / np.array(chunks_dm)
    return {"frames": frames, "chunk": chunk, "dm_env_frames_per_s": frames / t_dm,
            "torchrl_frames_per_s": frames / t_rl, "overhead_fraction": t_rl / t_dm - 1.0,
            "chunk_overhead_quartiles": [float(q) - 1.0 for q in np.percentile(ratio, [25, 50, 75])]}


def _collector_rate(task: str, frames: int, seed: int, sensors: tuple[str, ...], workers: int,
                    yielding: bool = True, driver_in_env: bool = False) -> dict[str, Any]:
    from torchrl.collectors import Collector
    from torchrl.envs import ParallelEnv

    from agents.rl.envs import ObservationDriverPolicy, copy_driver_action, make_env, parallel_env

    kwargs = {"task": task, "sensors": sensors}
    if driver_in_env:
        kwargs["driver_action"] = "pure_pursuit"
    if workers > 1:
        env = parallel_env(workers, **kwargs) if yielding else \
            ParallelEnv(workers, make_env, create_env_kwargs=kwargs, mp_start_method="fork")
    else:
        env = make_env(**kwargs)
    env.set_seed(seed)
    batch = 200
    policy = copy_driver_action if driver_in_env else ObservationDriverPolicy("pure_pursuit", workers)
    collector = Collector(env, policy=policy, frames_per_batch=batch, total_frames=frames + batch)
    res = _timed_batches(collector, warmup=1, workers=workers)
    if not env.is_closed:
        env.close()
    return res


def _async_collector_rate(task: str, frames: int, seed: int, sensors: tuple[str, ...],
                          workers: int) -> dict[str, Any]:
    """``workers`` one-environment collectors in their own processes (torchrl's ``MultiAsyncCollector``,
    the driver in each environment): no worker waits for another between steps. Timed from the arrival
    of the batch after every worker's first to the last; the partial batches before that clock and at
    its end about cancel in steady state."""
    import functools

    from torchrl.collectors import MultiAsyncCollector

    from agents.rl.envs import copy_driver_action, make_env

    batch = 200
    fn = functools.partial(make_env, task=task, sensors=sensors, driver_action="pure_pursuit")
    collector = MultiAsyncCollector([fn] * workers, policy=copy_driver_action, frames_per_batch=batch,
                                    total_frames=frames + workers * batch)
    collector.set_seed(seed)
    return _timed_batches(collector, warmup=workers, workers=workers)  # every worker's first batch untimed


def _timed_batches(collector, warmup: int, workers: int) -> dict[str, Any]:
    """Frames/s of a collector's batches after ``warmup`` untimed ones (worker start-up, first resets);
    shuts the collector down."""
    it = iter(collector)
    for _ in range(warmup):
        next(it)
    t0 = time.perf_counter()
    got = 0
    for td in it:
        got += td.numel()
    dt = time.perf_counter() - t0
    collector.shutdown()
    return {"frames": got, "wall_s": dt, "frames_per_s": got / dt, "workers": workers}


def interleaved(rows: dict[str, Any], rounds: int) -> list[dict[str, Any]]:
    """Each row's measurement ``rounds`` times, the rows taking turns (A, B, ..., A, B, ...), so that a
    drift of the machine's speed (30 % within minutes here) falls on all of them alike; a row's rate is
    its frames over its wall time summed over the rounds, with each round's rate beside it."""
    runs: dict[str, list[dict[str, Any]]] = {k: [] for k in rows}
    for _ in range(rounds):
        for k, fn in rows.items():
            runs[k].append(fn())
    out = []
    for k, rs in runs.items():
        row = {**rs[-1], "row": k, "frames": sum(r["frames"] for r in rs), "wall_s": sum(r["wall_s"] for r in rs)}
        row["frames_per_s"] = row["frames"] / row["wall_s"]
        row["rounds_frames_per_s"] = [r["frames_per_s"] for r in rs]
        out.append(row)
    return out


def main(argv: list[str] | None = None) -> int:
    from unicve_sim.io import atomic_write_json

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", default=None, help="where to write the JSON results")
    ap.add_argument("--task", default="bus_route", help="task to measure")
    ap.add_argument("--frames", type=int, default=2000, help="timed frames per row")
    ap.add_argument("--seed", type=int, default=0, help="seed of the first episode of every row")
    ap.add_argument("--rounds", type=int, default=2,
                    help="rounds of the rows the targets compare, interleaved (row A, row B, ..., A, B, ...)")
    ap.add_argument("--chunk", type=int, default=50, help="frames per turn of the paired wrapper measurement")
    ap.add_argument("--quick", action="store_true", help="a seconds-long smoke run (200 frames a row)")
    a = ap.parse_args(argv)
    frames = 200 if a.quick else a.frames
    if frames < 1:
        ap.error(f"--frames must be >= 1, got {frames}")
    if a.chunk < 1:
        ap.error(f"--chunk must be >= 1, got {a.chunk}")
    if a.rounds < 1:
        ap.error(f"--rounds must be >= 1, got {a.rounds}")
    if a.quick:
        a.rounds = 1
    single_thread_env()
    if hasattr(os, "sched_setaffinity"):  # `unicve-sim bench` pins to one core: the pair needs two
        os.sched_setaffinity(0, range(os.cpu_count() or 1))
    state, bev = (), ("bev",)
    f, sd = frames, a.seed
    rows = interleaved({
        "dm_env (no torchrl, no reward)": lambda: _dm_env_rate(a.task, f, sd, state, record_profiles=False),
        "torchrl rollout, reward w/o reference": lambda: _rollout_rate(a.task, f, sd, state, False),
        "Collector, 1 env": lambda: _collector_rate(a.task, f, sd, state, 1),
        "Collector, ParallelEnv(2)": lambda: _collector_rate(a.task, f, sd, state, 2),
        "Collector, 1 env, driver in the env": lambda: _collector_rate(a.task, f, sd, state, 1, driver_in_env=True),
        "Collector, ParallelEnv(2), driver in the envs": lambda: _collector_rate(a.task, f, sd, state, 2,
                                                                                driver_in_env=True),
        "MultiAsyncCollector, 2 workers, driver in the envs": lambda: _async_collector_rate(a.task, f, sd, state, 2),
    }, a.rounds)
    rows += interleaved({
        "dm_env, interaction profiles on": lambda: _dm_env_rate(a.task, f, sd, state),
        "torchrl rollout, full reward": lambda: _rollout_rate(a.task, f, sd, state, True),
        "Collector, torchrl's spinning ParallelEnv(2)": lambda: _collector_rate(a.task, f, sd, state, 2,
                                                                               yielding=False),
        "Collector, 1 env, BEV": lambda: _collector_rate(a.task, f, sd, bev, 1),
        "Collector, ParallelEnv(2), BEV": lambda: _collector_rate(a.task, f, sd, bev, 2),
    }, 1 if a.quick else max(1, a.rounds // 2))
    paired = _paired_overhead(a.task, a.rounds * f, sd, a.chunk)
    by = {r["row"]: r["frames_per_s"] for r in rows}
    overhead = paired["overhead_fraction"]
    apart = by["dm_env (no torchrl, no reward)"] / by["torchrl rollout, reward w/o reference"] - 1.0
    speedup = by["Collector, ParallelEnv(2)"] / by["Collector, 1 env"]
    speedup_bev = by["Collector, ParallelEnv(2), BEV"] / by["Collector, 1 env, BEV"]
    speedup_env = by["Collector, ParallelEnv(2), driver in the envs"] / by["Collector, 1 env, driver in the env"]
    speedup_async = by["MultiAsyncCollector, 2 workers, driver in the envs"] / by["Collector, 1 env, driver in the env"]
    profiles_ms = 1e3 * (1 / by["dm_env, interaction profiles on"] - 1 / by["dm_env (no torchrl, no reward)"])
    reference_ms = 1e3 * (1 / by["torchrl rollout, full reward"] - 1 / by["torchrl rollout, reward w/o reference"])
    targets = [target("torchrl wrapper + reward over dm_env, paired (fraction)", overhead, "<=", 0.10),
               target("ParallelEnv(2) over one env, state, driver in the parent (x)", speedup, ">=", 1.7),
               target("ParallelEnv(2) over one env, state, driver in the envs (x)", speedup_env, ">=", 1.7),
               target("two envs in MultiAsyncCollector over one env, state (x)", speedup_async, ">=", 1.7),
               target("ParallelEnv(2) over one env, BEV (x)", speedup_bev, ">=", 1.7)]
    out = {"machine": machine_info(), "task": a.task, "frames": frames, "seed": a.seed,
           "rounds": a.rounds, "load_average": list(os.getloadavg()), "rows": rows,
           "paired": paired,
           "derived": {"wrapper_overhead_fraction": overhead, "wrapper_overhead_fraction_rows_apart": apart,
                       "parallel_speedup_state": speedup,
                       "parallel_speedup_state_driver_in_envs": speedup_env,
                       "async_speedup_state": speedup_async,
                       "parallel_speedup_bev": speedup_bev, "reference_planner_ms_per_frame": reference_ms,
                       "interaction_profiles_ms_per_frame": profiles_ms},
           "targets": targets}
    print(markdown_table(rows, ["row", "frames", "frames_per_s", "wall_s", "rounds_frames_per_s"]))
    print(f"paired ({paired['frames']} frames, turns of {paired['chunk']}): dm_env "
          f"{paired['dm_env_frames_per_s']:.1f} frames/s, torchrl {paired['torchrl_frames_per_s']:.1f}; overhead "
          f"{100 * overhead:.1f} % (per-turn quartiles "
          f"{', '.join(f'{100 * q:.1f}' for q in paired['chunk_overhead_quartiles'])} %); rows apart {100 * apart:.1f} %")
    print(markdown_table(targets, ["target", "measured", "bar", "met"]))
    if a.json:
        atomic_write_json(a.json, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
