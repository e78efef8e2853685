"""``unicve-sim world-model train|eval|plot``: the joint trajectory prediction world model (JTPWM)."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path


def _train(a: argparse.Namespace) -> int:
    from agents.world_model.data import WindowConfig
    from agents.world_model.model import ModelConfig
    from agents.world_model.train import TrainConfig, train

    mcfg = ModelConfig(d_model=a.d_model, layers=a.layers, heads=a.heads, modes=a.modes, plan_drop=a.plan_drop)
    tcfg = TrainConfig(steps=a.steps, batch_size=a.batch_size, lr=a.lr, seed=a.seed, eval_interval=a.eval_interval,
                       windows=WindowConfig(agents=a.agents, map_tokens=a.map_tokens))
    res = train(a.data, a.out, mcfg, tcfg, progress=not a.no_progress)
    print(json.dumps({"out": str(a.out), "seed": a.seed, "parameters": res["parameters"],
                      "train_windows": res["train_windows"], "val_windows": res["val_windows"],
                      "best": res["best"], "train_wall_s": round(res["train_wall_s"], 1)}, indent=2))
    return 0


def _eval(a: argparse.Namespace) -> int:
    import torch

    from agents.data.store import load_dataset
    from agents.world_model.evaluate import evaluate_checkpoints, record_episodes
    from unicve_sim.io import atomic_write_json

    torch.set_num_threads(1)
    if (a.data is None) == (a.task is None):
        raise ValueError("give either --task (fresh episodes from --seed) or --data DIR ...")
    ds = load_dataset(a.data) if a.data else record_episodes(a.task, a.seed, a.episodes, a.max_steps,
                                                             progress=not a.no_progress)
    res = evaluate_checkpoints(a.checkpoint, ds, stride=a.stride)
    if a.json:
        atomic_write_json(a.json, res)
    if a.plot:
        from agents.world_model.plot import plot_reliability

        plot_reliability(res, a.plot)
    first = next(iter(res["models"].values()))
    brief = {"windows": res["windows"], "parameters": res["parameters"],
             "inference_ms_64_scenes": round(res["inference"]["median_ms"], 2),
             "model": {k: round(first["all"]["all"][k], 3) for k in
                       ("joint_minFDE_1", "joint_minFDE_6", "marginal_minFDE_6", "nll")},
             **{b: {k: round(res["baselines"][b]["all"]["all"][k], 3) for k in ("joint_minFDE_1", "nll")}
                for b in res["baselines"]}}
    print(json.dumps(brief, indent=2))
    return 0


def _plot(a: argparse.Namespace) -> int:
    import torch

    from agents.world_model.plot import plot_scenes
    from agents.world_model.train import load_checkpoint

    torch.set_num_threads(1)
    model, ck = load_checkpoint(a.checkpoint)
    paths = plot_scenes(model, ck, a.task, a.seed, a.steps, a.out, auto=a.auto, progress=not a.no_progress)
    print("\n".join(str(p) for p in paths))
    return 0


def _calibrate(a: argparse.Namespace) -> int:
    import torch

    from agents.data.store import load_dataset
    from agents.world_model.calibrate import calibrate_checkpoints

    torch.set_num_threads(1)
    res = calibrate_checkpoints(a.checkpoint, load_dataset(a.data), stride=a.stride)
    print(json.dumps(res, indent=2))
    return 0


def _speed(a: argparse.Namespace) -> int:
    from agents.data.store import load_dataset
    from agents.world_model.evaluate import compare_speed
    from unicve_sim.io import atomic_write_json

    res = compare_speed(a.checkpoint, load_dataset(a.data), batch=a.batch, repeats=a.repeats)
    if a.json:
        atomic_write_json(a.json, res)
    print(json.dumps(res, indent=2))
    return 0


def _suite(a: argparse.Namespace):
    from agents.world_model.experiments import SuiteConfig

    given = {"tasks": a.tasks, "parts": a.parts, "episodes": a.episodes, "test_episodes": a.test_episodes,
             "held_tasks": a.held_tasks, "max_steps": a.max_steps}
    return SuiteConfig(bus_route=not a.no_bus_route,
                       **{k: tuple(v) if isinstance(v, list) else v for k, v in given.items() if v is not None})


def _collect(a: argparse.Namespace) -> int:
    from agents.world_model.experiments import ensure_data

    made = ensure_data(Path(a.data_root), _suite(a), progress=not a.no_progress)
    print(json.dumps({"data_root": a.data_root, "recorded": [str(p) for p in made]}, indent=2))
    return 0


def _experiments(a: argparse.Namespace) -> int:
    from agents.world_model.experiments import render_results, run_experiments

    if a.render_only:
        cmd = f"unicve-sim world-model experiments --data-root {a.data_root} --out {a.out} --steps {a.steps}"
        print(render_results(Path(a.docs), cmd))
        return 0
    from agents.world_model.model import ModelConfig

    suite = None if a.no_collect else _suite(a)
    run_experiments(Path(a.data_root), Path(a.out), Path(a.docs), seeds=tuple(a.seeds), steps=a.steps,
                    ship=Path(a.ship) if a.ship else None, progress=not a.no_progress,
                    model_config=ModelConfig(d_model=a.d_model, layers=a.layers, heads=a.heads), suite=suite)
    return 0


def _suite_args(x: argparse.ArgumentParser) -> None:
    x.add_argument("--tasks", nargs="+", help="scenario tasks of the suite (default: the seven scenarios)")
    x.add_argument("--parts", type=int, nargs="+", help="suite parts (seed blocks) to record (default: 0 1)")
    x.add_argument("--episodes", type=int, help="episodes per task, part and noise kind (default: 5)")
    x.add_argument("--test-episodes", type=int, help="held-out episodes per task, seeds from 10000 (default: 3)")
    x.add_argument("--held-tasks", nargs="*", help="tasks that also get held-noise training episodes "
                                                   "(default: car_following overtake_lane_change lane_change)")
    x.add_argument("--no-bus-route", action="store_true", help="leave the bus_route episodes out of the suite")
    x.add_argument("--max-steps", type=int, default=None, help="cap every recorded episode (short runs)")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="unicve-sim world-model", description="joint trajectory prediction world model")
    sub = p.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("train", help="train on dataset directories written by `unicve-sim data collect`")
    t.add_argument("--data", nargs="+", required=True)
    t.add_argument("--out", required=True, help="checkpoint path (.pt)")
    t.add_argument("--steps", type=int, default=3000)
    t.add_argument("--batch-size", type=int, default=64)
    t.add_argument("--lr", type=float, default=2e-3)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--eval-interval", type=int, default=250)
    t.add_argument("--d-model", type=int, default=64)
    t.add_argument("--layers", type=int, default=2)
    t.add_argument("--heads", type=int, default=4)
    t.add_argument("--modes", type=int, default=6)
    t.add_argument("--plan-drop", type=float, default=0.5, help="share of training scenes without the plan input")
    t.add_argument("--agents", type=int, default=8, help="agents per scene (the bus and the nearest others)")
    t.add_argument("--map-tokens", type=int, default=24)
    t.add_argument("--no-progress", action="store_true")
    t.set_defaults(func=_train)
    e = sub.add_parser("eval", help="metrics of checkpoints and of CV/CTRV on fresh episodes (or a dataset)")
    e.add_argument("--checkpoint", nargs="+", required=True, help="one or several (training seeds: mean and spread)")
    e.add_argument("--task")
    e.add_argument("--seed", type=int, default=10000)
    e.add_argument("--episodes", type=int, default=3)
    e.add_argument("--max-steps", type=int, default=None)
    e.add_argument("--data", nargs="+", help="evaluate on recorded dataset directories instead")
    e.add_argument("--stride", type=int, default=2, help="one window every this many steps")
    e.add_argument("--json")
    e.add_argument("--plot", help="reliability plot (.png)")
    e.add_argument("--no-progress", action="store_true")
    e.set_defaults(func=_eval)
    q = sub.add_parser("plot", help="draw predicted modes over the map for chosen steps of an episode")
    q.add_argument("--checkpoint", required=True)
    q.add_argument("--task", required=True)
    q.add_argument("--seed", type=int, default=10000)
    q.add_argument("--steps", type=int, nargs="*", help="episode steps (default: where constant velocity misses most)")
    q.add_argument("--auto", type=int, default=2, help="how many steps to pick without --steps")
    q.add_argument("--out", required=True, help="directory for the PNGs")
    q.add_argument("--no-progress", action="store_true")
    q.set_defaults(func=_plot)
    c = sub.add_parser("calibrate", help="fit the mode logits' temperature on the training data's validation "
                                         "episodes and store it in the checkpoints")
    c.add_argument("--checkpoint", nargs="+", required=True)
    c.add_argument("--data", nargs="+", required=True, help="the training dataset directories (their validation seeds)")
    c.add_argument("--stride", type=int, default=2, help="one validation window every this many steps")
    c.set_defaults(func=_calibrate)
    v = sub.add_parser("speed", help="predict() time of checkpoints on one thread, interleaved on the same batch")
    v.add_argument("--checkpoint", nargs="+", required=True)
    v.add_argument("--data", nargs="+", required=True, help="dataset directories to draw the scenes from")
    v.add_argument("--batch", type=int, default=64)
    v.add_argument("--repeats", type=int, default=200)
    v.add_argument("--json")
    v.set_defaults(func=_speed)
    k = sub.add_parser("collect", help="record the suite's datasets that the data root lacks (what experiments uses)")
    k.add_argument("--data-root", required=True)
    _suite_args(k)
    k.add_argument("--no-progress", action="store_true")
    k.set_defaults(func=_collect)
    x = sub.add_parser("experiments", help="collect the missing datasets, train 3 seeds, calibrate, evaluate on the "
                                           "test directories, write results.md")
    x.add_argument("--data-root", required=True, help="train/ and test/ dataset folders; what is missing is recorded")
    x.add_argument("--no-collect", action="store_true", help="use the data root as it is (record nothing)")
    _suite_args(x)
    x.add_argument("--out", required=True)
    x.add_argument("--docs", default="docs/world_model")
    x.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    x.add_argument("--steps", type=int, default=3000)
    x.add_argument("--ship", help="copy the seed-0 checkpoint here (e.g. assets/world_model/jtpwm.pt)")
    x.add_argument("--d-model", type=int, default=64)
    x.add_argument("--layers", type=int, default=2)
    x.add_argument("--heads", type=int, default=4)
    x.add_argument("--render-only", action="store_true", help="only rewrite results.md from the docs' results.json")
    x.add_argument("--no-progress", action="store_true")
    x.set_defaults(func=_experiments)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
