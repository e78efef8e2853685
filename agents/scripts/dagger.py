"""DAgger (Ross, Gordon & Bagnell 2011): the clone drives, the expert labels the states it visits, retrain.

Behaviour cloning learns from the expert's own states only; where the clone's small mistakes take it,
nothing in the data says how to recover. DAgger aggregates those states, each labelled with the
expert's action, and clones the aggregate again::

    python -m agents.scripts.dagger --task bus_route --iterations 3 --episodes-per-iter 2 \\
        --out out/dagger_route --docs docs/learning/dagger_bus_route

Iteration 0 is BC on the expert data: ``learning_experiments.collect_expert`` records it (or
``--expert-data DIRS`` names recorded sets), and like that script's BC it clones the episodes the expert
completed. Iteration i >= 1 drives ``--episodes-per-iter`` episodes with ``executor =
policy:<iteration i-1's policy>`` and the expert labelling every step's ``expert_action``; each
``--beta-hold`` chunk of steps executes the expert's action instead with probability ``beta_i = beta0 x
decay^(i-1)`` (DAgger's mixture policy; 0.5, 0.25, 0.125 by default). BC is then retrained from scratch
on all the data so far with ``train.train`` (the project's BC, unchanged: iteration 0 is the baseline's
clone), and the policy is driven on the validation seeds under the test's rules.

Frames: an iteration is charged every environment frame recorded so far (all expert frames, those of
episodes the clone drops included, plus every DAgger frame). Seeds: expert data 2000 on (``EXPERT_SEED``),
the DAgger episodes of training seed k from ``k x TRAIN_SEED_STRIDE + DAGGER_SEED`` on, validation
``VALIDATION_SEEDS``, test ``TEST_SEED_BASE`` on; the test seeds are driven once, by the final policy,
and choose nothing. Finished steps are kept: a rerun with the same configuration skips them
(``--iterations`` may grow).
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from contextlib import nullcontext
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from agents.rl.intention import INTENTION_SOURCES
from agents.scripts.config import TEST_SEED_BASE, TRAIN_SEED_STRIDE, VALIDATION_SEEDS, TrainConfig
from agents.scripts.learning_experiments import (EXPERT_SEED, TEST_TABLE_HEADER, _mean_std, collect_expert, evaluate_policy,
                                                 expert_subset, run_one, test_table_row)
from unicve_sim.validation import check_fields

#: DAgger episodes of training seed k start at k x TRAIN_SEED_STRIDE + DAGGER_SEED (above the expert's
#: EXPERT_SEED .. EXPERT_SEED + 999, below the next training seed's block)
DAGGER_SEED = EXPERT_SEED + 1000
CONFIG_FILE = "dagger_config.json"
#: steps of train()'s own end-of-run check (see DaggerConfig.bc_config)
TRAIN_CHECK_STEPS = 1
#: what a rerun may change without invalidating finished iterations
EXTENDABLE = ("iterations", "test_episodes", "test_bc", "workers", "test_pick")
#: which iteration of each training seed the test drives: the last, or the one whose validation DS is highest
TEST_PICKS = ("last", "best_validation")
METRICS = ("route_completion", "driving_score", "extended_driving_score", "collisions", "completed")


@dataclass(frozen=True)
class DaggerConfig:
    """One DAgger experiment. ``bc_steps``: gradient steps of every iteration's BC (the data grows, the
    steps do not: 6000 is the bus_route baseline's). ``max_episode_steps`` truncates the DAgger episodes;
    validation and test episodes run under the test's rules (``evaluate_policy``), as the baseline's did."""

    task: str = "bus_route"
    iterations: int = 3
    episodes_per_iter: int = 2
    beta0: float = 0.5
    beta_decay: float = 0.5
    beta_hold: int = 5  # steps (0.5 s) per draw of who drives: the expert noise data's noise_hold
    bc_steps: int = 6000
    seeds: int = 1
    expert_episodes: int = 16
    expert_data: tuple[str, ...] = ()
    # expert datasets of other tasks (the scenario tasks), cloned beside the task's own: a bus_route
    # episode holds one pickup, one crosswalk and one overtake, a scenario episode is ~400 frames of one
    other_task_data: tuple[str, ...] = ()
    val_episodes: int = 5
    test_episodes: int = 10
    test_bc: bool = False  # also drive iteration 0's clone on the test seeds (the BC baseline, same seeds)
    test_pick: str = "last"  # TEST_PICKS: the test drives each seed's last iteration or its best-validated one
    max_episode_steps: int | None = 4000
    workers: int = 1  # training seeds run at once
    intention_obs: str | None = None  # the policies read pedestrian_intent from this source (recorded with it)
    stall_s: float | None = 30.0  # a DAgger episode ends after the bus stood this long with no red ahead
    teacher: str = "expert"  # the driver that labels the DAgger episodes (expert_on_request: see dagger.md)
    bus_stop_obs: bool = True  # the policies see the next bus bay (bus_stop_ahead)
    oncoming_obs: bool = False  # the policies see the nearest car coming in the opposite lane (oncoming_ahead)
    lead_obs: bool = False  # the policies see the nearest actor in the bus's corridor ahead (lead_ahead)
    intent_summary: bool = False  # NetworkConfig.intent_summary (with intention_obs)
    last_action_obs: bool = True  # NetworkConfig.last_action: the policies see their last action
    pedal_bins: int = 0  # NetworkConfig.pedal_bins: 0 clones by MSE, N >= 3 with a categorical pedal
    steer_nll_beta: float = 0.0  # TrainConfig.steer_nll_beta (with pedal_bins)
    bc_start_weight: float = 1.0  # TrainConfig.bc_start_weight: oversampling of the frames that start the bus

    def __post_init__(self) -> None:
        check_fields(self)
        for name in ("episodes_per_iter", "beta_hold", "bc_steps", "seeds", "val_episodes", "test_episodes",
                     "workers"):
            if getattr(self, name) < 1:
                raise ValueError(f"DaggerConfig.{name} must be >= 1, got {getattr(self, name)!r}")
        for name in ("iterations", "expert_episodes"):
            if getattr(self, name) < 0:
                raise ValueError(f"DaggerConfig.{name} must be >= 0, got {getattr(self, name)!r}")
        for name in ("beta0", "beta_decay"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 1.0):
                raise ValueError(f"DaggerConfig.{name} must be in [0, 1], got {v!r}")
        if self.val_episodes > len(VALIDATION_SEEDS):
            raise ValueError(f"DaggerConfig.val_episodes must be <= {len(VALIDATION_SEEDS)} (the validation "
                             f"seeds), got {self.val_episodes!r}")
        if self.test_pick not in TEST_PICKS:
            raise ValueError(f"DaggerConfig.test_pick must be one of {TEST_PICKS}, got {self.test_pick!r}")
        from agents.data.collect import check_driver_spec

        check_driver_spec(self.teacher, "DaggerConfig.teacher")
        if self.stall_s is not None and not (math.isfinite(self.stall_s) and self.stall_s > 0):
            raise ValueError(f"DaggerConfig.stall_s must be None or a finite number of seconds > 0, "
                             f"got {self.stall_s!r}")
        if self.max_episode_steps is not None and self.max_episode_steps < 1:
            raise ValueError(f"DaggerConfig.max_episode_steps must be None or >= 1, got {self.max_episode_steps!r}")
        if not self.expert_data and self.expert_episodes < 1:
            raise ValueError("DaggerConfig: expert_episodes must be >= 1 without expert_data")
        per_seed = self.iterations * self.episodes_per_iter
        if DAGGER_SEED + per_seed > TRAIN_SEED_STRIDE:
            raise ValueError(f"DaggerConfig: {self.iterations} iterations x {self.episodes_per_iter} episodes "
                             f"= {per_seed} DAgger seeds per training seed, more than the "
                             f"{TRAIN_SEED_STRIDE - DAGGER_SEED} its seed block holds")
        if (self.seeds - 1) * TRAIN_SEED_STRIDE + DAGGER_SEED + per_seed > VALIDATION_SEEDS[0]:
            raise ValueError(f"DaggerConfig.seeds = {self.seeds!r}: the DAgger seeds would reach the validation seeds")
        self.bc_config(("<expert data>",), 0)  # names the task or the intention source when it is unknown

    def beta(self, iteration: int) -> float:
        """The expert's share of the executed chunks in iteration ``iteration`` >= 1."""
        return self.beta0 * self.beta_decay ** (iteration - 1)

    def collection_seed(self, seed: int, iteration: int) -> int:
        """First episode seed of training seed ``seed``'s DAgger iteration ``iteration`` >= 1."""
        return seed * TRAIN_SEED_STRIDE + DAGGER_SEED + (iteration - 1) * self.episodes_per_iter

    def validation_seeds(self) -> list[int]:
        return list(VALIDATION_SEEDS[: self.val_episodes])

    def test_seeds(self) -> list[int]:
        return [TEST_SEED_BASE + i for i in range(self.test_episodes)]

    def bc_config(self, data: tuple[str, ...], seed: int) -> TrainConfig:
        """The BC run of an iteration: the learning comparison's BC (same networks, optimiser, batches and
        seed, so iteration 0 on the same data is its clone, weight for weight). ``train`` always ends with
        its own check under the training rules; DAgger's validation is ``evaluate_policy``, so that check
        is cut to TRAIN_CHECK_STEPS steps of one seed (on bus_route it would cost about a minute an
        iteration); its numbers in ``bc/result.json`` mean nothing."""
        from agents.rl.modules import NetworkConfig

        return TrainConfig(algo="bc", task=self.task, frames=self.bc_steps, bc_data=data, seed=seed,
                           checkpoint_every=self.bc_steps, eval_seeds=(VALIDATION_SEEDS[0],),
                           max_episode_steps=TRAIN_CHECK_STEPS, intention_obs=self.intention_obs,
                           steer_nll_beta=self.steer_nll_beta, bc_start_weight=self.bc_start_weight,
                           network=NetworkConfig(intention=self.intention_obs is not None,
                                                 intent_summary=self.intent_summary, bus_stop=self.bus_stop_obs,
                                                 oncoming=self.oncoming_obs, lead=self.lead_obs,
                                                 last_action=self.last_action_obs,
                                                 pedal_bins=self.pedal_bins))

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DaggerConfig:
        d = {k: v for k, v in d.items() if k in {f.name for f in fields(cls)}}
        d["expert_data"] = tuple(d.get("expert_data", ()))
        d["other_task_data"] = tuple(d.get("other_task_data", ()))
        d.setdefault("stall_s", None)  # runs from before the collection stall rule had none
        d.setdefault("teacher", "expert")
        d.setdefault("bus_stop_obs", False)  # runs from before the bus_stop_ahead observation
        d.setdefault("intent_summary", False)
        d.setdefault("oncoming_obs", False)
        d.setdefault("lead_obs", False)
        d.setdefault("last_action_obs", True)
        d.setdefault("pedal_bins", 0)
        d.setdefault("steer_nll_beta", 0.0)
        d.setdefault("bc_start_weight", 1.0)
        return cls(**d)


# -- data ----------------------------------------------------------------------------------------------------
def expert_data(cfg: DaggerConfig, out: Path) -> tuple[list[str], str, int, int]:
    """(expert dirs, the completed-episodes clone set, frames recorded, frames cloned) of iteration 0; the
    dirs hold the task's own sets, then ``other_task_data``'s."""
    dirs = [str(Path(d)) for d in cfg.expert_data] or collect_expert(cfg.task, out, cfg.expert_episodes,
                                                                     intention=cfg.intention_obs)
    dirs += [str(Path(d)) for d in cfg.other_task_data]
    recorded = sum(json.loads((Path(d) / "manifest.json").read_text())["transitions"] for d in dirs)
    clone, _, kept = expert_subset(cfg.task, out, dirs, 1.0)
    return dirs, clone, recorded, kept


def other_task_frames(cfg: DaggerConfig) -> dict[str, int]:
    """Frames recorded per task in ``other_task_data`` (a part of the expert frames)."""
    out: dict[str, int] = {}
    for d in cfg.other_task_data:
        m = json.loads((Path(d) / "manifest.json").read_text())
        out[m["task"]] = out.get(m["task"], 0) + int(m["transitions"])
    return out


def check_seeds(cfg: DaggerConfig, dirs: list[str]) -> None:
    """No DAgger episode reuses an expert, validation or test seed (a given --expert-data could hold any);
    ``other_task_data`` holds only other tasks' episodes (their seeds are other episodes)."""
    taken: dict[int, str] = {}
    others = {str(Path(d)) for d in cfg.other_task_data}
    for d in dirs:
        m = json.loads((Path(d) / "manifest.json").read_text())
        if d in others:
            if m["task"] == cfg.task:
                raise ValueError(f"other-task data {d} is of the task itself ({cfg.task!r}): give it as expert data")
            continue
        if m["task"] != cfg.task:
            raise ValueError(f"expert data {d} is of task {m['task']!r}, not {cfg.task!r}")
        taken.update({int(s): f"expert data {d}" for s in m["episode_seeds"]})
    taken.update({s: "the validation seeds" for s in VALIDATION_SEEDS})
    taken.update({s: "the test seeds" for s in cfg.test_seeds()})
    for seed in range(cfg.seeds):
        for it in range(1, cfg.iterations + 1):
            first = cfg.collection_seed(seed, it)
            clash = [s for s in range(first, first + cfg.episodes_per_iter) if s in taken]
            if clash:
                raise ValueError(f"DAgger seed {clash[0]} (training seed {seed}, iteration {it}) is one of "
                                 f"{taken[clash[0]]}")


def collect_iteration(cfg: DaggerConfig, seed: int, iteration: int, policy: Path, out: Path) -> dict[str, Any]:
    """The DAgger episodes of one iteration: ``policy`` executes, the expert labels (kept when on disk)."""
    from agents.data.collect import CollectConfig, collect

    if not (out / "manifest.json").exists():
        collect(CollectConfig(task=cfg.task, driver=cfg.teacher, episodes=cfg.episodes_per_iter,
                              seed=cfg.collection_seed(seed, iteration), max_steps=cfg.max_episode_steps,
                              noise_hold=cfg.beta_hold, executor=f"policy:{policy}",
                              expert_prob=cfg.beta(iteration), intention=cfg.intention_obs,
                              stall_s=cfg.stall_s), out, progress=False)
    return json.loads((out / "manifest.json").read_text())


# -- one training seed ---------------------------------------------------------------------------------------------
def run_iteration(cfg: DaggerConfig, seed: int, it: int, out: Path, clone: str, expert_frames: int) -> dict[str, Any]:
    """Iteration ``it`` of training seed ``seed`` (iteration ``it - 1`` finished): collect, retrain, validate;
    its row (read back when finished). One call a worker process: BC, HGNN-MSTF and the datasets of one
    iteration are freed with the process (five iterations in one process grew it to ~8 GB)."""
    import torch

    torch.set_num_threads(1)
    from unicve_sim.io import atomic_write_json

    root = out / f"seed{seed}"
    d = root / f"iter{it}"
    done = d / "iteration.json"
    if done.exists():
        return json.loads(done.read_text())
    data: tuple[str, ...] = (clone,)
    frames = expert_frames
    prev = json.loads((root / f"iter{it - 1}" / "iteration.json").read_text()) if it > 0 else None
    t0 = time.perf_counter()
    collected = None
    if prev is not None:
        data, frames = tuple(prev["bc_data"]), int(prev["frames"])
        m = collect_iteration(cfg, seed, it, Path(prev["policy"]), d / "data")
        data = (*data, str(d / "data"))
        frames += int(m["transitions"])
        collected = {"seeds": m["episode_seeds"], "frames": int(m["transitions"]), "beta": cfg.beta(it),
                     "executor": m["executor"], "per_episode": m["per_episode"]}
    t1 = time.perf_counter()
    result = run_one(cfg.bc_config(data, seed), d / "bc")
    t2 = time.perf_counter()
    policy = d / "bc" / "policy.pt"
    val = evaluate_policy(f"policy:{policy}", cfg.task, cfg.validation_seeds(), d / "validation.json")
    t3 = time.perf_counter()
    row = {"seed": seed, "iteration": it, "beta": cfg.beta(it) if it else 1.0, "frames": frames,
           "trained_frames": int(result["frames"]), "bc_data": list(data), "policy": str(policy),
           "collected": collected, "bc_wall_s": float(result["wall_s"]),
           "validation": {k: _mean_std(val, k)[0] for k in METRICS}, "validation_rows": val,
           "wall_s": {"collect": t1 - t0, "train": t2 - t1, "validate": t3 - t2}}
    atomic_write_json(done, row)
    v = row["validation"]
    print(f"seed {seed} iteration {it}: {frames} frames charged, {row['trained_frames']} trained on; "
          f"validation RC {v['route_completion']:.1f} DS {v['driving_score']:.1f} "
          f"completed {100 * v['completed']:.0f} % ({t3 - t0:.0f} s)", flush=True)
    return row


def run_seed(cfg: DaggerConfig, seed: int, out: Path, clone: str, expert_frames: int,
             submit=None) -> list[dict[str, Any]]:
    """Iterations 0..cfg.iterations of training seed ``seed``, each through ``submit`` (a worker pool's,
    or here and now); one row per iteration."""
    submit = submit or _run_now
    return [submit(run_iteration, cfg, seed, it, out, clone, expert_frames).result()
            for it in range(cfg.iterations + 1)]


# -- the experiment ----------------------------------------------------------------------------------------------
def check_resume(cfg: DaggerConfig, out: Path) -> None:
    """A rerun in the same --out must be the same experiment (only EXTENDABLE fields may change)."""
    from unicve_sim.io import atomic_write_json

    path = out / CONFIG_FILE
    if path.exists():
        saved = DaggerConfig.from_dict(json.loads(path.read_text()))
        if replace(saved, **{k: getattr(cfg, k) for k in EXTENDABLE}) != cfg:
            diff = {k: (getattr(saved, k), getattr(cfg, k)) for k in saved.to_dict()
                    if k not in EXTENDABLE and getattr(saved, k) != getattr(cfg, k)}
            raise ValueError(f"{out} holds a DAgger run with another configuration ({path}): "
                             f"(saved, given) {diff}; choose another --out")
    atomic_write_json(path, cfg.to_dict())


class _Done:
    """A call already made, read like a future: one code path with and without a worker pool."""

    def __init__(self, value: Any):
        self.value = value

    def result(self) -> Any:
        return self.value


def _run_now(fn, *args) -> _Done:
    return _Done(fn(*args))


def run(cfg: DaggerConfig, out: Path, command: str = "") -> dict[str, Any]:
    """Every training seed's DAgger loop, then the test episodes of the final policies; the results dict."""
    from agents.worker_pool import worker_pool

    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    check_resume(cfg, out)
    dirs, clone, expert_frames, cloned = expert_data(cfg, out)
    check_seeds(cfg, dirs)
    print(f"expert frames {expert_frames} ({cloned} in completed episodes: iteration 0 clones those)", flush=True)
    parallel = cfg.workers > 1 and cfg.seeds > 1
    # a fresh process per iteration and per test (max_tasks_per_child=1); one thread per training seed
    # hands its iterations to the pool in order, so no seed waits for another's iteration
    with worker_pool(min(cfg.workers, cfg.seeds), max_tasks_per_child=1) if parallel else nullcontext() as pool:
        submit = pool.submit if pool is not None else _run_now
        seeds = ThreadPoolExecutor(cfg.seeds)
        try:
            chains = [seeds.submit(run_seed, cfg, s, out, clone, expert_frames, submit) for s in range(cfg.seeds)]
            curves = [c.result() for c in chains]
        finally:  # never wait here for a seed's thread: on SIGTERM the pool must end its workers first
            seeds.shutdown(wait=False, cancel_futures=True)
        finals = {f"dagger_seed{s}": picked(cfg, rows) for s, rows in enumerate(curves)}
        if cfg.test_bc:
            finals.update({f"bc_seed{s}": rows[0] for s, rows in enumerate(curves)})
        tests = {name: submit(evaluate_policy, f"policy:{r['policy']}", cfg.task, cfg.test_seeds(),
                              out / f"seed{r['seed']}" / f"test_eval_iter{r['iteration']}.json")
                 for name, r in finals.items()}
        evals = {name: f.result() for name, f in tests.items()}
    summary = [test_summary(cfg, algo, evals, curves) for algo in ("dagger", "bc") if f"{algo}_seed0" in evals]
    return {"task": cfg.task, "command": command, "config": cfg.to_dict(), "expert_data": dirs,
            "expert_frames": expert_frames, "expert_frames_cloned": cloned,
            "other_task_frames": other_task_frames(cfg), "test_seeds": cfg.test_seeds(),
            "validation_seeds": cfg.validation_seeds(), "iterations": iteration_summary(curves), "curves": curves,
            "summary": summary, "evaluations": evals, "wall_s": time.perf_counter() - t0}


def picked(cfg: DaggerConfig, rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The iteration of one training seed that the test drives (``cfg.test_pick``); the validation
    seeds alone choose it, the earliest of equal validation DS."""
    if cfg.test_pick == "last":
        return rows[-1]
    return max(rows, key=lambda r: (r["validation"]["driving_score"], -r["iteration"]))


def iteration_summary(curves: list[list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """Per iteration: mean and std over training seeds of the validation metrics and the frames."""
    out = []
    for it in range(min(len(c) for c in curves)):
        rows = [c[it] for c in curves]
        r: dict[str, Any] = {"iteration": it, "beta": rows[0]["beta"], "seeds": len(rows)}
        for k in ("frames", "trained_frames"):
            r[k], r[f"{k}_std_over_seeds"] = _mean_std(rows, k)
        for k in METRICS:
            r[k], r[f"{k}_std_over_seeds"] = _mean_std([row["validation"] for row in rows], k)
        col = [row["collected"] for row in rows if row["collected"]]
        if col:
            eps = [e for c in col for e in c["per_episode"]]
            r["collection_route_completion"] = float(np.mean([e["route_completion"] for e in eps]))
            r["collection_policy_share"] = float(sum(e["executor_steps"] for e in eps) / sum(e["steps"] for e in eps))
        out.append(r)
    return out


def test_summary(cfg: DaggerConfig, algo: str, evals: dict[str, list[dict]],
                 curves: list[list[dict[str, Any]]]) -> dict[str, Any]:
    """One test-table row: mean over training seeds of each seed's test mean, and the std over seeds."""
    names = sorted(n for n in evals if n.startswith(f"{algo}_seed"))
    per_seed = [{k: _mean_std(evals[n], k)[0] for k in METRICS} for n in names]
    row: dict[str, Any] = {"algo": algo, "seeds": len(names)}
    for k in METRICS:
        row[k], row[f"{k}_std_over_seeds"] = _mean_std(per_seed, k)
    final = [picked(cfg, c) if algo == "dagger" else c[0] for c in curves]
    row["iteration"] = final[0]["iteration"]
    row["iterations"] = [r["iteration"] for r in final]
    row["env_frames"] = float(np.mean([r["frames"] for r in final]))
    # choosing by validation needs every iteration run: the run's frames, whatever it picked
    row["run_env_frames"] = float(np.mean([c[-1]["frames"] for c in curves]))
    row["updates_mean"] = 0.0  # BC: gradient steps, not RL updates (as in the learning comparison's table)
    # the run's wall time up to that policy: collection, training and validation of every iteration so far
    # (every iteration when the validation chose among them)
    upto = [len(c) if algo == "dagger" and cfg.test_pick == "best_validation" else f["iteration"] + 1
            for c, f in zip(curves, final)]
    row["wall_s_mean"] = float(np.mean([sum(sum(r["wall_s"].values()) for r in c[:n]) for c, n in zip(curves, upto)]))
    return row


# -- reports -----------------------------------------------------------------------------------------------------
def _f(r: dict[str, Any], k: str, scale: float = 1.0, digits: int = 1) -> str:
    v, s = scale * r[k], scale * r[f"{k}_std_over_seeds"]
    return f"{v:.{digits}f} ({s:.{digits}f})" if r["seeds"] > 1 else f"{v:.{digits}f}"


def _other_tasks(res: dict[str, Any]) -> str:
    other = res.get("other_task_frames") or {}
    if not other:
        return ""
    parts = ", ".join(f"{t} {n}" for t, n in sorted(other.items()))
    return f" Of the recorded frames, {sum(other.values())} are other tasks' expert episodes ({parts})."


def _iterations(r: dict[str, Any]) -> str:
    its = r.get("iterations", [r["iteration"]])
    if len(set(its)) == 1:
        return f"iteration {its[0]}"
    return (f"iterations {' / '.join(map(str, its))} of the training seeds, the run "
            f"{r.get('run_env_frames', r['env_frames']):.0f} frames; their own")


def markdown(res: dict[str, Any]) -> str:
    cfg = res["config"]
    intro = (f"Iteration 0 clones the expert: {res['expert_frames']} expert frames recorded, "
             f"{res['expert_frames_cloned']} of them in episodes the expert completed (what BC clones)."
             f"{_other_tasks(res)} Each later "
             f"iteration drives {cfg['episodes_per_iter']} episode(s) with the previous policy executing and the "
             f"expert labelling every step (the expert executes a {cfg['beta_hold']}-step chunk with probability "
             f"beta), then retrains BC ({cfg['bc_steps']} steps, from scratch) on everything so far. Env frames: "
             f"every environment frame recorded up to that iteration (expert frames of dropped episodes "
             f"included). {cfg['seeds']} training seed(s): mean (std over seeds).")
    val = (f"Validation: {len(res['validation_seeds'])} seed(s) from {res['validation_seeds'][0]}, the test's "
           f"rules (collisions do not end an episode, 60 s standing still does). Collection RC: the DAgger "
           f"episodes' route completion (the mixture drove them).")
    lines = [f"# DAgger on `{res['task']}`", "", "Made by", "", "```bash", res["command"], "```", "", intro, "",
             val, "",
             ("| iteration | beta | env frames | frames trained on | val RC | val DS | val completed "
              "| collection RC | policy's share of executed steps |"),
             "|---|---|---|---|---|---|---|---|---|"]
    for r in res["iterations"]:
        share = f"{100 * r['collection_policy_share']:.0f} %" if "collection_policy_share" in r else "-"
        crc = f"{r['collection_route_completion']:.1f}" if "collection_route_completion" in r else "-"
        lines.append(f"| {r['iteration']} | {r['beta']:.3g} | {r['frames']:.0f} | {r['trained_frames']:.0f} | "
                     f"{_f(r, 'route_completion')} | {_f(r, 'driving_score')} | {_f(r, 'completed', 100, 0)} % | "
                     f"{crc} | {share} |")
    seeds = res["test_seeds"]
    pick = ("the final policy" if cfg.get("test_pick", "last") == "last" else
            "each training seed's iteration with the highest validation DS (the validation seeds chose it)")
    test = (f"Test: {len(seeds)} held-out seeds ({seeds[0]}..{seeds[-1]}), driven once by {pick} "
            f"(mean over training seeds, std over seeds), in the columns of the learning comparison's table.")
    lines += ["", test, "", *TEST_TABLE_HEADER]
    lines += [test_table_row(f"{r['algo']} ({_iterations(r)}, {r['env_frames']:.0f} frames)", r)
              for r in res["summary"]]
    return "\n".join(lines) + "\n"


def plot_curves(res: dict[str, Any], path: Path) -> None:
    """Validation DS and RC against the environment frames charged: one thin line a seed, the mean bold."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from unicve_sim.io import atomic_path

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, key, label in zip(axes, ("driving_score", "route_completion"), ("validation DS", "validation RC")):
        for rows in res["curves"]:
            ax.plot([r["frames"] for r in rows], [r["validation"][key] for r in rows], "o-", color="tab:purple",
                    alpha=0.3, lw=1)
        it = res["iterations"]
        fr = np.array([r["frames"] for r in it])
        m = np.array([r[key] for r in it])
        s = np.array([r[f"{key}_std_over_seeds"] for r in it])
        ax.plot(fr, m, "o-", color="tab:purple", lw=2.5, label=f"DAgger (mean of {len(res['curves'])})")
        ax.fill_between(fr, m - s, m + s, color="tab:purple", alpha=0.12)
        for r in it:
            ax.annotate(str(r["iteration"]), (r["frames"], r[key]), textcoords="offset points", xytext=(4, 4),
                        fontsize=8)
        ax.set_xlabel("environment frames (expert + DAgger)")
        ax.set_ylabel(label)
        ax.set_ylim(0, 105)
        ax.legend(loc="lower right")
    fig.suptitle(f"{res['task']}: DAgger iterations (0 = BC on the expert data)")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format=Path(path).suffix.lstrip(".") or "png")
    plt.close(fig)


def write_results(res: dict[str, Any], out: Path, docs: Path | None) -> None:
    from unicve_sim.io import atomic_write_json, atomic_write_text

    atomic_write_json(out / "results.json", res)
    if docs is not None:
        docs.mkdir(parents=True, exist_ok=True)
        atomic_write_json(docs / "results.json", res)
        atomic_write_text(docs / "results.md", markdown(res))
        plot_curves(res, docs / "learning_curves.png")


def build_parser() -> argparse.ArgumentParser:
    d = DaggerConfig()
    p = argparse.ArgumentParser(prog="python -m agents.scripts.dagger", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--task", default=d.task)
    p.add_argument("--out", type=Path, required=True, help="data, policies and evaluations (resumable)")
    p.add_argument("--docs", type=Path, default=None, help="write results.md, results.json and the curves here")
    p.add_argument("--iterations", type=int, default=d.iterations, help="DAgger iterations after iteration 0 (BC)")
    p.add_argument("--episodes-per-iter", type=int, default=d.episodes_per_iter, help="DAgger episodes per iteration")
    p.add_argument("--beta0", type=float, default=d.beta0, help="expert share of the executed chunks in iteration 1")
    p.add_argument("--beta-decay", type=float, default=d.beta_decay, help="beta_i = beta0 x decay^(i-1)")
    p.add_argument("--beta-hold", type=int, default=d.beta_hold, help="steps per draw of who executes")
    p.add_argument("--bc-steps", type=int, default=d.bc_steps, help="BC gradient steps per iteration")
    p.add_argument("--seeds", type=int, default=d.seeds, help="training seeds (each runs the whole loop)")
    p.add_argument("--expert-episodes", type=int, default=d.expert_episodes,
                   help="expert episodes recorded for iteration 0 (without --expert-data)")
    p.add_argument("--expert-data", nargs="*", default=[], help="recorded expert datasets to use instead")
    p.add_argument("--other-task-data", nargs="*", default=[],
                   help="recorded expert datasets of other tasks (e.g. the scenario tasks), cloned beside the "
                        "task's own in every iteration")
    p.add_argument("--val-episodes", type=int, default=d.val_episodes, help="validation seeds per iteration")
    p.add_argument("--test-episodes", type=int, default=d.test_episodes, help="held-out test episodes, final policy")
    p.add_argument("--test-bc", action="store_true", help="drive iteration 0's clone on the test seeds too")
    p.add_argument("--test-pick", choices=TEST_PICKS, default=d.test_pick,
                   help="the iteration of each training seed the test drives: the last, or the one with the "
                        "highest validation DS (chosen by the validation seeds alone)")
    p.add_argument("--max-episode-steps", type=int, default=d.max_episode_steps, help="truncate DAgger episodes")
    p.add_argument("--workers", type=int, default=d.workers, help="training seeds run at once")
    p.add_argument("--intention-obs", choices=INTENTION_SOURCES, default=None,
                   help="policies read pedestrian intentions from this source (the data records them)")
    p.add_argument("--teacher", default=d.teacher,
                   help="driver that labels the DAgger episodes (expert, or expert_on_request: pickups only "
                        "once the hail is made)")
    p.add_argument("--no-bus-stop-obs", dest="bus_stop_obs", action="store_false",
                   help="policies without the next bus bay (bus_stop_ahead), as before it existed")
    p.add_argument("--oncoming-obs", action="store_true",
                   help="policies see the nearest car coming in the opposite lane out to 150 m (oncoming_ahead)")
    p.add_argument("--lead-obs", action="store_true",
                   help="policies see the nearest actor in the bus's corridor ahead out to 100 m (lead_ahead)")
    p.add_argument("--intent-summary", action="store_true",
                   help="with --intention-obs: the highest P(pickup), P(yield) straight into the state MLP too")
    p.add_argument("--no-last-action", dest="last_action_obs", action="store_false",
                   help="policies without their last throttle, brake and steer (ego_state's last three columns)")
    p.add_argument("--pedal-bins", type=int, default=d.pedal_bins,
                   help="clone with a categorical over this many pedal values (one mode, not the average; 0: MSE)")
    p.add_argument("--steer-nll-beta", type=float, default=d.steer_nll_beta,
                   help="with --pedal-bins: beta of the steer's beta-NLL (0: plain NLL; 1: squared-error gradients)")
    p.add_argument("--bc-start-weight", type=float, default=d.bc_start_weight,
                   help="BC batches draw frames where the teacher starts the bus (below 1 m/s, pedal on) this "
                        "many times as often (1: uniform)")
    p.add_argument("--stall-s", type=float, default=d.stall_s,
                   help="end a DAgger episode after the bus stood this long with no red light ahead")
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    p = build_parser()
    a = p.parse_args(argv)
    try:
        cfg = DaggerConfig(task=a.task, iterations=a.iterations, episodes_per_iter=a.episodes_per_iter,
                           beta0=a.beta0, beta_decay=a.beta_decay, beta_hold=a.beta_hold, bc_steps=a.bc_steps,
                           seeds=a.seeds, expert_episodes=a.expert_episodes, expert_data=tuple(a.expert_data),
                           other_task_data=tuple(a.other_task_data),
                           val_episodes=a.val_episodes, test_episodes=a.test_episodes, test_bc=a.test_bc,
                           test_pick=a.test_pick,
                           max_episode_steps=a.max_episode_steps, workers=a.workers,
                           intention_obs=a.intention_obs, stall_s=a.stall_s, teacher=a.teacher,
                           bus_stop_obs=a.bus_stop_obs, intent_summary=a.intent_summary,
                           oncoming_obs=a.oncoming_obs, lead_obs=a.lead_obs,
                           last_action_obs=a.last_action_obs,
                           pedal_bins=a.pedal_bins, steer_nll_beta=a.steer_nll_beta,
                           bc_start_weight=a.bc_start_weight)
    except ValueError as e:
        p.error(str(e))
    res = run(cfg, a.out, command=shlex.join(["python", "-m", "agents.scripts.dagger", *argv]))
    write_results(res, a.out, a.docs)
    print(markdown(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
