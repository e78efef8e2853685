"""The results table: train JTPWM with 3 seeds, evaluate them and CV/CTRV on the held-out test episodes.

``unicve-sim world-model experiments --data-root out/wm/data --out out/wm/exp`` first records, with the
project's collector, every dataset of the suite (``SuiteConfig``) that the data root lacks (train/: seeds
< 10000; test/: seeds from 10000; finished directories are skipped), trains one checkpoint per seed, fits
each one's logit temperature on the validation episodes, evaluates them together, and writes
``results.json``, ``results.md`` and the reliability plot into ``docs_dir``.
"""

from __future__ import annotations

import shutil
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from agents.world_model.model import ModelConfig
from agents.world_model.train import TrainConfig, train
from unicve_sim.validation import check_fields

if TYPE_CHECKING:
    from agents.data.collect import CollectConfig

SCENARIO_NAMES = {"unprotected_left_turn": "left-turn stream", "narrow_road_encounter": "narrow road, oncoming car",
                  "overtake_lane_change": "overtaking", "car_following": "car following", "bus_route": "bus_route",
                  "bus_stop_pickup": "bus stop pickup", "crosswalk_yield": "crosswalk yield", "lane_change": "lane change"}


SUITE_TASKS = ("unprotected_left_turn", "bus_stop_pickup", "narrow_road_encounter", "crosswalk_yield",
               "overtake_lane_change", "car_following", "lane_change")
TEST_SEED = 10000


@dataclass(frozen=True)
class SuiteConfig:
    """The world model's datasets: clean and noisy (sigma 0.1) expert on the scenario tasks for training and
    validation (seeds < 10000), clean expert on held-out seeds from 10000 (test), and held noise (sigma 0.3,
    a new draw every 1 s) where other vehicles drive behind or beside the bus, so that its future departs
    from what its past implies and the followers' reactions are in the data. Part p records ``episodes``
    episodes from seed p * episodes (clean) and 500 + p * episodes (noisy) per task, and one ``bus_route``
    episode of each kind (seeds p and 500 + p)."""

    tasks: tuple[str, ...] = SUITE_TASKS
    parts: tuple[int, ...] = (0, 1)
    episodes: int = 5
    test_episodes: int = 3
    held_tasks: tuple[str, ...] = ("car_following", "overtake_lane_change", "lane_change")
    bus_route: bool = True
    max_steps: int | None = None  # a step cap per episode (short runs); None: the task's own length

    def __post_init__(self) -> None:
        check_fields(self)
        for name in ("episodes", "test_episodes"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        if any((not isinstance(p, int)) or p < 0 or 500 + (p + 1) * self.episodes > TEST_SEED for p in self.parts):
            raise ValueError(f"parts must be integers >= 0 whose seeds stay below 500 + ... < {TEST_SEED}, "
                             f"got {self.parts!r}")
        import tasks

        for t in self.tasks + self.held_tasks:
            if t not in tasks.names():
                raise ValueError(f"unknown task {t!r} in the suite (known: {sorted(tasks.names())})")


def suite_plan(cfg: SuiteConfig = SuiteConfig()) -> list[tuple[str, CollectConfig]]:
    """(directory under the data root, what to record there) for every dataset of the suite."""
    from agents.data.collect import CollectConfig

    def c(task, seed, episodes, noise=0.0, hold=1):
        return CollectConfig(task=task, episodes=episodes, seed=seed, action_noise=noise, noise_hold=hold,
                             max_steps=cfg.max_steps)

    plan = []
    for p in cfg.parts:
        for t in cfg.tasks:
            plan.append((f"train/{t}-clean-p{p}", c(t, p * cfg.episodes, cfg.episodes)))
            plan.append((f"train/{t}-noisy-p{p}", c(t, 500 + p * cfg.episodes, cfg.episodes, 0.1)))
        if cfg.bus_route:
            plan.append((f"train/bus_route-clean-p{p}", c("bus_route", p, 1)))
            plan.append((f"train/bus_route-noisy-p{p}", c("bus_route", 500 + p, 1, 0.1)))
    plan += [(f"test/{t}", c(t, TEST_SEED, cfg.test_episodes)) for t in cfg.tasks]
    if cfg.bus_route:
        plan.append(("test/bus_route", c("bus_route", TEST_SEED, 1)))
    plan += [(f"train/{t}-held", c(t, 700, cfg.episodes, 0.3, 10)) for t in cfg.held_tasks]
    if cfg.bus_route and cfg.held_tasks:
        plan.append(("train/bus_route-held", c("bus_route", 700, 1, 0.3, 10)))
    return plan


def ensure_data(root: Path, cfg: SuiteConfig = SuiteConfig(), progress: bool = True) -> list[Path]:
    """Record the suite's datasets that ``root`` lacks (a directory without ``manifest.json``, e.g. from an
    interrupted run, is recorded again); return the directories recorded now."""
    from agents.data.collect import collect

    made = []
    plan = [(root / d, c) for d, c in suite_plan(cfg) if not (root / d / "manifest.json").is_file()]
    for i, (d, c) in enumerate(plan):
        if progress:
            print(f"[{i + 1}/{len(plan)}] collecting {d} ({c.task}, {c.episodes} episodes from seed {c.seed})",
                  flush=True)
        collect(c, d, progress=progress, overwrite=True)
        made.append(d)
    return made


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
    lines += ["", "## Calibration of the scene-mode probabilities (all agents, no plan)", ""]
    lines += _calibration_lines(res)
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
    per_seed = [r["all"]["reliability"] for r in res["models"].values()]
    off = [b_ for r in per_seed for b_ in r["bins"] if abs(b_["observed"] - b_["mean_predicted"]) > 0.1]
    lines.append(f"- reliability within 0.1 in every bin (after temperature scaling): {'met' if not off else 'NOT met'}"
                 + ("" if not off else " (" + "; ".join(
                     f"bin {b_['lo']:.1f}-{b_['hi']:.1f}: observed {b_['observed']:.2f} vs predicted "
                     f"{b_['mean_predicted']:.2f}, n={b_['count']}, 95 % CI {_ci(b_)}"
                     + (", the interval reaches the 0.1 band" if _ci_reaches(b_) else ", outside the 0.1 band even "
                        "at the interval's edge") for b_ in off) + ")"))
    lines.append(f"- a batch of 64 scenes, M = 6, <= 5 ms on one CPU thread: {inf['median_thread_ms']:.2f} ms thread time, "
                 f"{inf['median_ms']:.2f} ms wall -> {'met' if inf['median_thread_ms'] <= 5.0 else 'NOT met'} on this shared machine")
    lines += ["", "## Size, speed, training", "",
              f"- parameters: {res['parameters']:,}",
              f"- inference (`JTPWM.predict`, with the plan token): batch of {inf['batch']} scenes, M = {inf['modes']}, "
              f"{inf['agents']} agent slots ({inf.get('present_agents', inf['agents']):.1f} present on average) and "
              f"{inf['map_tokens']} map tokens a scene, one CPU thread: median "
              f"{inf['median_ms']:.2f} ms wall, {inf['median_thread_ms']:.2f} ms thread CPU time (p90 {inf['p90_ms']:.2f} ms wall) "
              "on the shared 2-core machine",
              "- training: " + "; ".join(f"seed {t['seed']}: {t['train_wall_s'] / 60:.1f} min, {t['steps']} steps, "
                                         f"best val NLL {t['best']['val_nll']:.3f} at step {t['best']['step']}"
                                         for t in train_info),
              f"- training windows: {train_info[0]['train_windows']}, validation windows: {train_info[0]['val_windows']} "
              "(episodes whose seed % 5 == 4)", ""]
    return "\n".join(lines)


def _ci(b_: dict) -> str:
    return f"{b_['ci95'][0]:.2f}-{b_['ci95'][1]:.2f}" if "ci95" in b_ else "-"


def _ci_reaches(b_: dict) -> bool:
    """Whether the bin's 95 % interval of the observed rate overlaps predicted +- 0.1."""
    lo, hi = b_.get("ci95", (b_["observed"], b_["observed"]))
    return lo <= b_["mean_predicted"] + 0.1 and hi >= b_["mean_predicted"] - 0.1


def _calibration_lines(res: dict) -> list[str]:
    """The reliability tables after and before temperature scaling, the temperatures and the ECEs."""
    names = list(res["models"])
    temps = res.get("temperature", {})
    cal = res.get("calibration", {})
    lines = [("Each (scene, mode) pair: predicted probability against whether that mode was the scene's joint-best "
              "(by joint ADE); in brackets the mean predicted probability, the number of pairs and the 95 % Wilson "
              "interval of the observed rate. The logits are divided by a temperature T fitted per checkpoint on the "
              "training data's validation episodes (seed % 5 == 4, with and without the plan input; never the test "
              "episodes), minimising the cross-entropy of the joint-best mode. ![reliability](reliability.png)"), ""]
    for n in names:
        c = cal.get(n) or {}
        t = temps.get(n)
        lines.append(f"- {n}: T = {t:.3f}" + (f", fitted on {c['pairs']} validation (scene, setting) pairs from "
                                             f"{c['val_windows']} windows: cross-entropy {c['val_cross_entropy_before']:.4f} "
                                             f"-> {c['val_cross_entropy_after']:.4f} nats (uniform: "
                                             f"{np.log(res['inference']['modes']):.4f})"
                                             if c else "") if t is not None else f"- {n}: no temperature (T = 1)")
    for key, title in (("reliability", "after temperature scaling"), ("reliability_uncalibrated", "before (T = 1)")):
        per_seed = [r["all"].get(key) for r in res["models"].values()]
        if any(r is None for r in per_seed):
            continue
        lines += ["", f"{title}:", "", "| bin | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
        for lo in sorted({b_["lo"] for r in per_seed for b_ in r["bins"]}):
            cells = []
            for r in per_seed:
                hit = [x for x in r["bins"] if x["lo"] == lo]
                cells.append(f"{hit[0]['observed']:.2f} ({hit[0]['mean_predicted']:.2f}, n={hit[0]['count']}, "
                             f"{_ci(hit[0])})" if hit else "-")
            lines.append(f"| {lo:.1f}-{lo + 0.1:.1f} | {' | '.join(cells)} |")
        lines += ["", f"ECE {title}: " + ", ".join(f"{r['ece']:.3f}" for r in per_seed)]
    return lines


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
                    suite: SuiteConfig | None = SuiteConfig(), train_config: TrainConfig | None = None,
                    stride: int = 2) -> dict:
    """Collect what the data root lacks (``suite``; None: use the data root as it is), train the seeds
    (skipping finished checkpoints), calibrate those without a temperature, evaluate, write the docs."""
    import torch

    from agents.data.store import load_dataset
    from agents.world_model.calibrate import calibrate_checkpoints
    from agents.world_model.evaluate import evaluate_checkpoints
    from agents.world_model.plot import plot_reliability
    from unicve_sim.io import atomic_write_json, atomic_write_text, read_torch

    torch.set_num_threads(1)
    if suite is not None:
        ensure_data(data_root, suite, progress=progress)
    train_ds = load_dataset(_dirs(data_root / "train"))
    out.mkdir(parents=True, exist_ok=True)
    infos = []
    base = train_config or TrainConfig()
    for s in seeds:
        ck = out / f"jtpwm_seed{s}.pt"
        if not ck.exists():
            train(train_ds, ck, model_config, replace(base, steps=steps, seed=s), progress=progress)
        if "temperature" not in read_torch(ck, "world-model checkpoint"):
            calibrate_checkpoints([ck], train_ds)  # a checkpoint from before calibration was part of training
        meta = read_torch(ck, "world-model checkpoint")
        infos.append({"seed": s, "train_wall_s": float(meta["train_wall_s"]), "steps": steps, "best": meta["metrics"],
                      **meta["meta"]})
    del train_ds
    test = load_dataset(_dirs(data_root / "test"))
    res = evaluate_checkpoints([out / f"jtpwm_seed{s}.pt" for s in seeds], test, stride=stride)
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
