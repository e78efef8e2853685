"""Evaluation of JTPWM checkpoints against CV and CTRV on the same windows.

The windows come from a dataset directory or from fresh episodes recorded here with the project's
collector (``collect`` on the task from the given seed, clean expert), so any unseen seed can be used.
Three settings are reported:

* ``all``: every agent, the bus included, no plan input (the world model as a predictor);
* ``others``: the other agents only, no plan input;
* ``others_plan``: the other agents only, the bus's recorded future given as the plan input (what the
  critic uses: how the others react to what the bus does).

Several checkpoints (training seeds) are evaluated on the same windows; ``aggregate`` gives the mean
and the population standard deviation over them.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from agents.data.store import Dataset
from agents.world_model.baselines import BASELINES, as_mixture
from agents.world_model.data import WindowConfig, gather_windows, window_starts
from agents.world_model.metrics import MetricAccumulator
from agents.world_model.train import load_checkpoint, window_groups

SETTINGS = ("all", "others", "others_plan")


def record_episodes(task: str, seed: int, episodes: int, max_steps: int | None = None, progress: bool = True) -> Dataset:
    """Fresh clean-expert episodes from ``seed`` (in memory), as a Dataset."""
    from agents.data.collect import CollectConfig, collect

    td, mp, manifest = collect(CollectConfig(task=task, episodes=episodes, seed=seed, max_steps=max_steps,
                                             reward=False), out=None, progress=progress)
    td["dataset"] = torch.zeros(td.batch_size[0], dtype=torch.int64)
    return Dataset(td, mp, (manifest,))


def _mask_for(batch: dict, setting: str) -> torch.Tensor:
    m = batch["fut_mask"].clone()
    if setting != "all":
        m[:, 0] = False
    return m


def evaluate(models: Sequence[tuple[str, torch.nn.Module, dict]], ds: Dataset, stride: int = 2,
             window_config: WindowConfig | None = None, batch_size: int = 256) -> dict:
    """Metrics of every model (per setting) and of the baselines, overall and per task."""
    wcfg = window_config or WindowConfig(**models[0][2]["window_config"])
    rows = window_starts(ds.transitions, stride)
    if len(rows) == 0:
        raise ValueError("no complete 4 s windows in the evaluation episodes (too short?)")
    groups = window_groups(ds, rows)
    acc = {(name, s): MetricAccumulator() for name, _, _ in models for s in SETTINGS}
    scales = models[0][2]["baseline_scales"]
    for b in BASELINES:
        for s in ("all", "others"):
            acc[(b, s)] = MetricAccumulator()
    for i in range(0, len(rows), batch_size):
        batch = gather_windows(ds.transitions, ds.map, rows[i:i + batch_size], wcfg)
        g = groups[i:i + batch_size]
        with torch.no_grad():
            for name, model, _ in models:
                for s in SETTINGS:
                    loc, scale, logits = model(batch, s == "others_plan")
                    acc[(name, s)].add(loc, scale, logits, batch["fut"], _mask_for(batch, s), g,
                                       raw_logits=logits * model.temperature)
            for b in BASELINES:
                loc, scale, logits = as_mixture(b, batch, scales[b])
                for s in ("all", "others"):
                    acc[(b, s)].add(loc, scale, logits, batch["fut"], _mask_for(batch, s), g)
    out: dict = {"windows": len(rows), "stride": stride, "tasks": sorted(set(groups.tolist())),
                 "models": {}, "baselines": {}}
    for (name, s), a in acc.items():
        target = out["baselines"] if name in BASELINES else out["models"]
        target.setdefault(name, {})[s] = a.summary()
        if name not in BASELINES:
            target[name][s]["reliability"] = a.reliability()
            target[name][s]["reliability_uncalibrated"] = a.reliability(raw=True)
    out["aggregate"] = aggregate([out["models"][n] for n, _, _ in models])  # one model: its values, std 0
    return out


def aggregate(per_model: list[dict]) -> dict:
    """Mean and population std over models of every numeric metric (same nesting)."""
    def rec(items):
        first = items[0]
        if isinstance(first, dict):
            return {k: rec([it[k] for it in items]) for k in first if all(k in it for it in items)}
        if isinstance(first, (int, float)) and not isinstance(first, bool):
            v = np.asarray(items, float)
            return {"mean": float(v.mean()), "std": float(v.std())}
        return None
    return {s: {g: rec([m[s][g] for m in per_model]) for g in per_model[0][s] if not g.startswith("reliability")}
            for s in per_model[0]}


def timing_batch(ds: Dataset, wcfg: WindowConfig, batch: int = 64, all_present: bool = False) -> dict:
    """``batch`` scenes whose windows are spread evenly over ``ds`` (what :func:`inference_time` times);
    ``all_present`` marks every slot present (the worst case, what a dense 8-agent scene costs)."""
    rows = window_starts(ds.transitions, 1)
    if len(rows) == 0:
        raise ValueError("the dataset has no complete window to time on")
    b = gather_windows(ds.transitions, ds.map, rows[torch.linspace(0, len(rows) - 1, batch).long()], wcfg)
    if all_present:
        b["valid"] = torch.ones_like(b["valid"])
    return b


def time_predict(models: dict[str, torch.nn.Module], batches: dict[str, dict], repeats: int = 50,
                 use_plan: bool = True) -> dict:
    """Median wall and thread time (ms) of each model's ``predict`` on its batch, interleaved call by call
    on one thread, so that a shared machine's load falls on all of them alike; the first calls (a
    compiled model's compilation among them) are left out."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        wall: dict[str, list[float]] = {n: [] for n in models}
        cpu: dict[str, list[float]] = {n: [] for n in models}
        with torch.inference_mode():
            for n, m in models.items():
                for _ in range(5):
                    m.predict(batches[n], use_plan)
            for _ in range(repeats):
                for n, m in models.items():
                    t, c = time.perf_counter(), time.thread_time()
                    m.predict(batches[n], use_plan)
                    wall[n].append(time.perf_counter() - t)
                    cpu[n].append(time.thread_time() - c)  # excludes time this thread waited for a shared core
    finally:
        torch.set_num_threads(threads)
    return {n: {"median_ms": 1e3 * float(np.median(wall[n])), "p10_ms": 1e3 * float(np.percentile(wall[n], 10)),
                "p90_ms": 1e3 * float(np.percentile(wall[n], 90)),
                "median_thread_ms": 1e3 * float(np.median(cpu[n]))} for n in models}


def inference_time(model: torch.nn.Module, ds: Dataset, wcfg: WindowConfig, batch: int = 64, repeats: int = 50,
                   use_plan: bool = True, all_present: bool = False) -> dict:
    """Median wall and thread time of ``model.predict`` on ``batch`` scenes on one thread (what the critic
    calls), the scenes' windows spread evenly over ``ds``. The model's cost grows with the agents present
    (its per-agent layers run on those only): ``present_agents`` is their mean a scene (see
    :func:`timing_batch` for ``all_present``)."""
    b = timing_batch(ds, wcfg, batch, all_present)
    return {"batch": batch, "modes": int(model.config.modes), "agents": wcfg.agents, "map_tokens": wcfg.map_tokens,
            "present_agents": float(b["valid"].float().sum(1).mean()),
            **time_predict({"model": model}, {"model": b}, repeats, use_plan)["model"],
            "parameters": int(sum(p.numel() for p in model.parameters()))}


def compare_speed(checkpoints: Sequence[str | os.PathLike], ds: Dataset, batch: int = 64, repeats: int = 200) -> dict:
    """``predict`` times of several checkpoints on the same scenes, interleaved (:func:`time_predict`)."""
    stems = [Path(c).stem for c in checkpoints]
    names = [f"{Path(c).parent.name}/{Path(c).stem}" if stems.count(Path(c).stem) > 1 else Path(c).stem
             for c in checkpoints]  # same file names from different runs stay apart
    if len(set(names)) < len(names):
        raise ValueError(f"the same checkpoint is given twice: {[str(c) for c in checkpoints]}")
    loaded = {n: load_checkpoint(c) for n, c in zip(names, checkpoints)}
    batches = {n: timing_batch(ds, WindowConfig(**ck["window_config"]), batch) for n, (_, ck) in loaded.items()}
    times = time_predict({n: m for n, (m, _) in loaded.items()}, batches, repeats)
    return {n: {"parameters": int(sum(p.numel() for p in m.parameters())), "model_config": ck["model_config"],
                **times[n], "batch": batch, "modes": int(m.config.modes)} for n, (m, ck) in loaded.items()}


def plan_sensitivity(model: torch.nn.Module, ds: Dataset, wcfg: WindowConfig, stride: int = 2,
                     batch_size: int = 256) -> dict:
    """How much the others' predicted futures move when the bus's plan changes from its recorded future
    to stopping where it is (a plan of zeros): the expected final position (probability-weighted over the
    modes) of every other agent, and of followers (behind the bus in its lane, within 30 m). A model that
    ignored the plan would give 0."""
    rows = window_starts(ds.transitions, stride)
    shift_all, shift_follow, gap_follow = [], [], []
    with torch.no_grad():
        for i in range(0, len(rows), batch_size):
            b = gather_windows(ds.transitions, ds.map, rows[i:i + batch_size], wcfg)
            moving = b["plan"][:, -1].norm(dim=-1) > 5.0  # the bus drives on in its recorded future
            loc_r, p_r = model.predict(b, True)
            stop = dict(b, plan=torch.zeros_like(b["plan"]))
            loc_s, p_s = model.predict(stop, True)
            end_r = (loc_r[..., -1, :] * p_r[:, :, None, None]).sum(1)  # (B,N,2)
            end_s = (loc_s[..., -1, :] * p_s[:, :, None, None]).sum(1)
            d = (end_r - end_s).norm(dim=-1)
            xy = b["hist"][:, :, -1, :2]
            ok = b["valid"].clone()
            ok[:, 0] = False
            ok &= moving[:, None]
            follow = ok & (xy[..., 0] < -3.0) & (xy[..., 0] > -30.0) & (xy[..., 1].abs() < 1.5)
            shift_all.append(d[ok])
            shift_follow.append(d[follow])
            gap_follow.append((end_r[..., 0] - end_s[..., 0])[follow])
    a, f, g = torch.cat(shift_all), torch.cat(shift_follow), torch.cat(gap_follow)
    return {"windows_bus_moving": int(sum(len(x) for x in shift_all) > 0 and len(rows)),
            "others": len(a), "mean_shift_m": float(a.mean()) if len(a) else None,
            "followers": len(f), "follower_mean_shift_m": float(f.mean()) if len(f) else None,
            "follower_mean_forward_shift_m": float(g.mean()) if len(g) else None}


def evaluate_checkpoints(checkpoints: Sequence[str | os.PathLike], ds: Dataset, stride: int = 2) -> dict:
    models = []
    for c in checkpoints:
        m, ck = load_checkpoint(c)
        models.append((Path(c).stem, m, ck))
    res = evaluate(models, ds, stride)
    res["checkpoints"] = [str(c) for c in checkpoints]
    res["temperature"] = {n: float(m.temperature) for n, m, _ in models}
    res["calibration"] = {n: ck.get("calibration") for n, _, ck in models}
    res["parameters"] = int(models[0][2]["parameters"])
    res["inference"] = inference_time(models[0][1], ds, WindowConfig(**models[0][2]["window_config"]))
    res["plan_sensitivity"] = {n: plan_sensitivity(m, ds, WindowConfig(**ck["window_config"]), stride)
                               for n, m, ck in models}
    res["data"] = [{"task": m["task"], "episode_seeds": m["episode_seeds"], "transitions": m["transitions"]}
                   for m in ds.manifests]
    return res
