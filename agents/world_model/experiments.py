"""The results table: train JTPWM with 3 seeds, evaluate them and CV/CTRV on the held-out test episodes.

``unicve-sim world-model experiments --data-root out/wm/data --out out/wm/exp`` reads the datasets that
``agents/data/collect_suite.sh out/wm/data`` records (train/: seeds < 10000; test/: seeds from 10000),
trains one checkpoint per seed, evaluates them together, and writes ``results.json``, ``results.md``,
the reliability plot and the scene pictures into ``docs_dir``.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Sequence

import numpy as np

from agents.world_model.model import ModelConfig
from agents.world_model.train import TrainConfig, train

SCENARIO_NAMES = {"unprotected_left_turn": "left-turn stream", "narrow_road_encounter": "narrow road, oncoming car",
                  "overtake_lane_change": "overtaking", "car_following": "car following", "bus_route": "bus_route",
                  "bus_stop_pickup": "bus stop pickup", "crosswalk_yield": "crosswalk yield", "lane_change": "lane change"}


def _dirs(root: Path) -> list[Path]:
    d = sorted(p for p in root.iterdir() if (p / "manifest.json").is_file())
    if not d:
        raise ValueError(f"no dataset directories under {root}")
    return d


def _fmt(agg: dict | None, key: str, digits: int = 2) -> str:
    if agg is None or key not in agg:
        return "-"
    v = agg[key]
    return f"{v['mean']:.{digits}f} ± {v['std']:.{digits}f}" if isinstance(v, dict) else f"{v:.{digits}f}"


def results_markdown(res: dict, train_info: list[dict], command: str) -> str:
    """The tables of results.md from an evaluation result (several checkpoints)."""
    agg = res["aggregate"]
    base = res["baselines"]
    seeds = len(res["checkpoints"])
    lines = [
        "# JTPWM results", "",
        f"Made by `{command}` on {res['windows']} held-out test windows (one every {res['stride']} steps; "
        f"test episodes seeded from 10000, training and validation seeds below 10000). Model: mean ± std over "
        f"{seeds} training seeds; CV and CTRV are deterministic (their K = 6 equals K = 1). Errors in metres at "
        "3 s (FDE) or averaged over 0.1-3 s (ADE); miss = final error > 2 m; NLL in nats per (agent, step) point.", "",
        "## All agents (the bus included), no plan input", "",
        "| metric | JTPWM | CV | CTRV | JTPWM vs CV |", "|---|---|---|---|---|"]
    a = agg["all"]["all"]
    for k in ("joint_minFDE_6", "joint_minFDE_1", "joint_minADE_6", "joint_minADE_1", "marginal_minFDE_6",
              "marginal_minFDE_1", "marginal_minADE_6", "marginal_minADE_1", "joint_miss_rate_6", "joint_miss_rate_1",
              "marginal_miss_rate_6", "marginal_miss_rate_1", "nll"):
        cv, ctrv = base["cv"]["all"]["all"][k], base["ctrv"]["all"]["all"][k]
        rel = f"{100 * (a[k]['mean'] / cv - 1):+.0f} %" if k != "nll" and cv > 0 else "-"
        lines.append(f"| {k} | {_fmt(a, k, 3)} | {cv:.3f} | {ctrv:.3f} | {rel} |")
    lines += ["", "## Per scenario: joint minFDE at 3 s (all agents, no plan)", "",
              "| task | windows | JTPWM K=6 | JTPWM K=1 | CV | CTRV | K=6 vs CV | K=1 vs CV |", "|---|---|---|---|---|---|---|---|"]
    for task in res["tasks"]:
        m = agg["all"].get(task)
        cv = base["cv"]["all"][task]["joint_minFDE_1"]
        ctrv = base["ctrv"]["all"][task]["joint_minFDE_1"]
        n = base["cv"]["all"][task]["scenes"]
        lines.append(f"| {SCENARIO_NAMES.get(task, task)} | {n} | {_fmt(m, 'joint_minFDE_6')} | {_fmt(m, 'joint_minFDE_1')} | "
                     f"{cv:.2f} | {ctrv:.2f} | {100 * (m['joint_minFDE_6']['mean'] / cv - 1):+.0f} % | "
                     f"{100 * (m['joint_minFDE_1']['mean'] / cv - 1):+.0f} % |")
    lines += ["", "## The other agents only: with and without the bus's plan as input", "",
              "| metric | JTPWM, plan | JTPWM, no plan | CV | CTRV |", "|---|---|---|---|---|"]
    for k in ("joint_minFDE_6", "joint_minFDE_1", "marginal_minFDE_6", "marginal_minADE_6", "joint_miss_rate_6", "nll"):
        lines.append(f"| {k} | {_fmt(agg['others_plan']['all'], k, 3)} | {_fmt(agg['others']['all'], k, 3)} | "
                     f"{base['cv']['others']['all'][k]:.3f} | {base['ctrv']['others']['all'][k]:.3f} |")
    lines += ["", "## Calibration of the scene-mode probabilities (all agents, no plan)", "",
              "Each (scene, mode) pair: predicted probability against whether that mode was the scene's joint-best "
              "(by joint ADE). ![reliability](reliability.png)", "",
              "| bin | per seed: observed (mean predicted, pairs) |", "|---|---|"]
    per_seed = [r["all"]["reliability"] for r in res["models"].values()]
    for lo in sorted({b_["lo"] for r in per_seed for b_ in r["bins"]}):
        cells = []
        for r in per_seed:
            hit = [x for x in r["bins"] if x["lo"] == lo]
            cells.append(f"{hit[0]['observed']:.2f} ({hit[0]['mean_predicted']:.2f}, n={hit[0]['count']})" if hit else "-")
        lines.append(f"| {lo:.1f}-{lo + 0.1:.1f} | {'; '.join(cells)} |")
    lines.append("")
    lines.append("ECE per seed: " + ", ".join(f"{r['ece']:.3f}" for r in per_seed))
    inf = res["inference"]
    lines += ["", "## Plan sensitivity", "",
              "How far the others' expected final positions (probability-weighted over the modes) move when the plan "
              "switches from the bus's recorded future to stopping where it is (windows where the bus drives on "
              "at least 5 m); followers: behind the bus in its lane within 30 m; forward shift > 0 means the "
              "follower is predicted further ahead when the bus drives on than when it stops.", "",
              "| seed | others | mean shift (m) | followers | follower shift (m) | follower forward shift (m) |",
              "|---|---|---|---|---|---|"]
    for name, ps in res["plan_sensitivity"].items():
        f = lambda v: "-" if v is None else f"{v:.3f}"
        lines.append(f"| {name} | {ps['others']} | {f(ps['mean_shift_m'])} | {ps['followers']} | "
                     f"{f(ps['follower_mean_shift_m'])} | {f(ps['follower_mean_forward_shift_m'])} |")
    lines += ["", "## Targets", ""]
    cv_all = base["cv"]["all"]["all"]
    for k, target in (("joint_minFDE_6", 0.40), ("joint_minFDE_1", 0.25)):
        red = 1 - a[k]["mean"] / cv_all[k]
        lines.append(f"- {k} at least {target:.0%} below CV: {red:.1%} below -> {'met' if red >= target else 'NOT met'}")
    worse = [f"{t} ({k})" for t in res["tasks"] for k in ("joint_minFDE_6", "joint_minFDE_1")
             if agg["all"][t][k]["mean"] > base["cv"]["all"][t]["joint_minFDE_1"]]
    lines.append(f"- per-scenario rows never worse than CV: {'met' if not worse else 'NOT met: ' + ', '.join(worse)}")
    off = [(r["bins"], b_) for r in per_seed for b_ in r["bins"] if abs(b_["observed"] - b_["mean_predicted"]) > 0.1]
    big = [b_ for _, b_ in off if b_["count"] >= 100]
    lines.append(f"- reliability within 0.1 in every bin: {'met' if not off else 'NOT met'} "
                 f"({len(off)} bins of {sum(len(r['bins']) for r in per_seed)} over the seeds are off, "
                 f"{len(big)} of them with >= 100 pairs)")
    lines.append(f"- a batch of 64 scenes, M = 6, <= 5 ms on one CPU thread: {inf['median_thread_ms']:.2f} ms thread time, "
                 f"{inf['median_ms']:.2f} ms wall -> {'met' if inf['median_thread_ms'] <= 5.0 else 'NOT met'} on this shared machine")
    lines += ["", "## Size, speed, training", "",
              f"- parameters: {res['parameters']:,}",
              f"- inference (`JTPWM.predict`, with the plan token): batch of {inf['batch']} scenes, M = {inf['modes']}, "
              f"{inf['agents']} agents and {inf['map_tokens']} map tokens a scene, one CPU thread: median "
              f"{inf['median_ms']:.2f} ms wall, {inf['median_thread_ms']:.2f} ms thread CPU time (p90 {inf['p90_ms']:.2f} ms wall) "
              "on the shared 2-core machine",
              "- training: " + "; ".join(f"seed {t['seed']}: {t['train_wall_s'] / 60:.1f} min, {t['steps']} steps, "
                                         f"best val NLL {t['best']['val_nll']:.3f} at step {t['best']['step']}"
                                         for t in train_info),
              f"- training windows: {train_info[0]['train_windows']}, validation windows: {train_info[0]['val_windows']} "
              "(episodes whose seed % 5 == 4)", ""]
    return "\n".join(lines)


def render_results(docs_dir: Path, command: str) -> Path:
    """Rewrite results.md and reliability.png from an existing results.json (no training, no evaluation)."""
    import json

    from agents.world_model.plot import plot_reliability
    from unicve_sim.io import atomic_write_text

    res = json.loads((docs_dir / "results.json").read_text())
    plot_reliability(res, docs_dir / "reliability.png")
    return atomic_write_text(docs_dir / "results.md", results_markdown(res, res["training"], command))


def run_experiments(data_root: Path, out: Path, docs_dir: Path, seeds: Sequence[int] = (0, 1, 2), steps: int = 3000,
                    ship: Path | None = None, progress: bool = True, model_config: ModelConfig = ModelConfig(),
                    train_only: bool = False) -> dict:
    """Train the seeds (skipping finished checkpoints), evaluate, write the docs."""
    from agents.data.store import load_dataset
    from agents.world_model.evaluate import evaluate_checkpoints
    from agents.world_model.plot import plot_reliability
    from unicve_sim.io import atomic_write_json, atomic_write_text

    import torch

    torch.set_num_threads(1)
    train_ds = load_dataset(_dirs(data_root / "train"))
    out.mkdir(parents=True, exist_ok=True)
    infos = []
    for s in seeds:
        ck = out / f"jtpwm_seed{s}.pt"
        if not ck.exists():
            train(train_ds, ck, model_config, TrainConfig(steps=steps, seed=s), progress=progress)
        meta = torch.load(ck, map_location="cpu", weights_only=True)
        infos.append({"seed": s, "train_wall_s": float(meta["train_wall_s"]), "steps": steps, "best": meta["metrics"],
                      **meta["meta"]})
    del train_ds
    test = load_dataset(_dirs(data_root / "test"))
    res = evaluate_checkpoints([out / f"jtpwm_seed{s}.pt" for s in seeds], test, stride=2)
    res["training"] = infos
    docs_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_json(docs_dir / "results.json", res)
    plot_reliability(res, docs_dir / "reliability.png")
    cmd = f"unicve-sim world-model experiments --data-root {data_root} --out {out} --steps {steps}"
    if model_config != ModelConfig():
        cmd += f" --d-model {model_config.d_model} --layers {model_config.layers} --heads {model_config.heads}"
    cmd += f" --docs {docs_dir}"
    atomic_write_text(docs_dir / "results.md", results_markdown(res, infos, cmd))
    if ship is not None:
        ship.parent.mkdir(parents=True, exist_ok=True)
        tmp = ship.with_suffix(".tmp")
        shutil.copyfile(out / f"jtpwm_seed{seeds[0]}.pt", tmp)
        tmp.replace(ship)
    return res
