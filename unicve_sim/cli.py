"""The ``unicve-sim`` command."""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import time
from pathlib import Path
from typing import Callable, Sequence

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")


def _table(rows: list[dict], cols: Sequence[str]) -> str:
    widths = {c: max(len(c), *(len(str(r.get(c, ""))) for r in rows)) for c in cols}
    out = ["| " + " | ".join(c.ljust(widths[c]) for c in cols) + " |",
           "|" + "|".join("-" * (widths[c] + 2) for c in cols) + "|"]
    for r in rows:
        out.append("| " + " | ".join(str(r.get(c, "")).ljust(widths[c]) for c in cols) + " |")
    return "\n".join(out)


def _fmt(x: float, nd: int = 2) -> str:
    return f"{x:.{nd}f}"


# -- list -------------------------------------------------------------------------------------------------
def cmd_list(args) -> int:
    import tasks

    for name, desc in tasks.describe().items():
        print(f"{name:24s} {desc}")
    return 0


# -- run --------------------------------------------------------------------------------------------------
def episode_seeds(seed: int, episodes: int) -> list[int]:
    """The seed of each episode of ``run --seed S --episodes N``: S, S+1, ..., S+N-1.

    ``run TASK --seed <episode's seed> --episodes 1`` then replays that episode alone.
    """
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"--seed must be an integer >= 0, got {seed!r}")
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {episodes!r}")
    if seed + episodes > 2 ** 32:
        raise ValueError(f"episode seeds {seed}..{seed + episodes - 1} pass 2**32 - 1, the largest seed")
    return [seed + k for k in range(episodes)]


def run_many(task: str, driver: str, seed: int, episodes: int, video: str | None = None, layout: str = "chase",
             progress: bool = True, options: dict | None = None, max_steps: int | None = None):
    """``episodes`` episodes of ``driver`` on ``task``, episode k seeded ``seed + k`` (one compiled
    environment, reseeded at every reset); the first one filmed to ``video``. Returns (runs, summary)."""
    import tasks

    from agents.drivers import make_driver
    from unicve_sim.metrics import summarize
    from unicve_sim.progress import EpisodeProgress
    from unicve_sim.runner import run_episode

    seeds = episode_seeds(seed, episodes)
    drv = make_driver(driver)  # an unknown driver fails before the town is compiled
    vconfig = _video_config(layout, seed)
    env = tasks.load(task, seed=seed, **(options or {}))
    runs = []
    for k, s in enumerate(seeds):
        vpath = video if video is not None and k == 0 else None
        of = f" episode {k + 1}/{episodes}" if episodes > 1 else ""
        bar = EpisodeProgress(f"{task}/{driver}{of} seed {s}", disable=not progress)
        try:
            run = run_episode(env, drv, video=vpath, meta={"seed": s, "episode": k, "driver": driver},
                              video_config=vconfig, max_steps=max_steps, seed=s, progress=bar)
        except BaseException:
            bar.close()
            raise
        r = run.record.result
        bar.close(status=r.status.value, DS=f"{r.driving_score:.1f}")  # the line stays, with the score
        runs.append(run)
    summary = summarize([r.record.result for r in runs])
    return runs, summary


VIDEO_LAYOUTS = ("chase", "mosaic")


def _video_config(layout: str, seed: int = 0):
    from unicve_sim.render.video import VideoConfig

    if layout == "chase":
        return VideoConfig()
    if layout == "mosaic":
        from unicve_sim.render.mosaic import MosaicConfig

        return MosaicConfig(seed=seed)
    raise ValueError(f"unknown video layout {layout!r}; valid: {', '.join(VIDEO_LAYOUTS)}")


EPISODE_COLS = ["episode", "seed", "status", "RC", "penalty", "DS", "inf/km", "sim_s", "wall_s"]


def _episode_rows(runs) -> list[dict]:
    rows = []
    for i, run in enumerate(runs):
        r = run.record.result
        rows.append({"episode": i, "seed": run.record.meta.get("seed", ""), "status": r.status.value,
                     "RC": _fmt(r.route_completion, 1),
                     "penalty": _fmt(r.infraction_penalty, 3), "DS": _fmt(r.driving_score, 1),
                     "inf/km": _fmt(r.infractions_per_km, 2), "sim_s": _fmt(r.duration_s, 1),
                     "wall_s": _fmt(run.wall_s, 1)})
    return rows


def cmd_run(args) -> int:
    from unicve_sim.io import atomic_write_json

    if args.max_steps is not None and args.max_steps < 1:
        raise ValueError(f"--max-steps must be >= 1, got {args.max_steps}")
    runs, summary = run_many(args.task, args.driver, args.seed, args.episodes, args.video, args.layout,
                             progress=not args.no_progress, max_steps=args.max_steps)
    rows = _episode_rows(runs)
    rows.append({"episode": "mean", "RC": _fmt(summary["route_completion"], 1),
                 "penalty": _fmt(summary["infraction_penalty"], 3), "DS": _fmt(summary["driving_score"], 1),
                 "inf/km": _fmt(summary["infractions_per_km"], 2)})
    print(_table(rows, EPISODE_COLS))
    per_scenario = mean_scenarios(runs)
    if per_scenario:
        print(f"\nper scenario (mean over {len(runs)} episodes)")
        print(_table(scenario_rows(per_scenario), SCENARIO_COLS))
        summary["scenarios"] = per_scenario
    if args.json:
        atomic_write_json(args.json, {"task": args.task, "driver": args.driver, "seed": args.seed,
                                      "seeds": [r.record.meta["seed"] for r in runs],
                                      "seeding": "episode k is seeded seed + k", "max_steps": args.max_steps,
                                      "episodes": [r.record.to_dict() for r in runs], "summary": summary})
        print(f"wrote {args.json}")
    if args.video:
        print(f"wrote {args.video}")
    return 0


# -- demo -------------------------------------------------------------------------------------------------
def cmd_demo(args) -> int:
    from unicve_sim.io import atomic_write_json

    if args.max_steps is not None and args.max_steps < 1:
        raise ValueError(f"--max-steps must be >= 1, got {args.max_steps}")
    import tasks

    from agents.drivers import make_driver

    tasks.task_class(args.task)  # bad names and seeds fail before anything is written
    make_driver(args.driver)
    episode_seeds(args.seed, 1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    video = out / "demo.mp4"
    t0 = time.perf_counter()
    runs, _ = run_many(args.task, args.driver, args.seed, 1, str(video), layout=args.layout, progress=True,
                       max_steps=args.max_steps)
    t1 = time.perf_counter()
    run = runs[0]
    r = run.record.result
    print(_table(_episode_rows(runs), EPISODE_COLS))
    scen = run.record.meta.get("scenarios")
    if scen:
        print(_table(scenario_rows(scen), SCENARIO_COLS))
    _save_poster(video, out / "demo_frame.png", run.video_frames, _video_config(args.layout).fps)
    wall = time.perf_counter() - t0
    split = {"setup": t1 - t0 - run.wall_s, "episode": run.wall_s, "poster": time.perf_counter() - t1,
             **run.timings}
    print(f"route completion {r.route_completion:.1f}% in {r.duration_s:.1f} s simulated, {wall:.1f} s wall")
    print(wall_split(wall, split))
    atomic_write_json(out / "demo_metrics.json", {**run.record.to_dict(), "wall_s": wall, "wall_split_s": split})
    print(f"wrote {video}, {out / 'demo_metrics.json'} and {out / 'demo_frame.png'}")
    return 0


def wall_split(wall: float, t: dict[str, float]) -> str:
    """Where a demo's wall time went, in words (the mosaic's stages overlap the simulation: say how)."""
    lines = [(f"wall {wall:.1f} s: setup {t['setup']:.1f} s (compiling the town), episode {t['episode']:.1f} s, "
              f"poster {t['poster']:.1f} s")]
    if "capture" in t:  # the mosaic: its frames are made on two threads beside the simulation
        lines.append(f"  the episode's thread: simulate {t['simulate']:.1f} s, hand frames over and wait for "
                     f"the renderer {t['capture']:.1f} s")
        lines.append(f"  beside it, CPU: render {t['render_cpu']:.1f} s (cameras {t['cameras_cpu']:.1f}, LiDAR "
                     f"{t['lidar_cpu']:.1f}, panels {t['compose_cpu'] + t['inputs_cpu']:.1f}) and encode "
                     f"{t['encode_cpu']:.1f} s on two render threads; ffmpeg {t['encoder_cpu']:.1f} s in its "
                     f"own process")
    elif "render" in t:  # the chase camera renders inside the environment's steps
        lines.append(f"  in the episode: simulate {t['simulate']:.1f} s, render {t['render']:.1f} s, encode "
                     f"{t['encode']:.1f} s (plus ffmpeg {t['encoder_cpu']:.1f} s CPU in its own process)")
    else:
        lines.append(f"  in the episode: simulate {t['simulate']:.1f} s")
    return "\n".join(lines)


SCENARIO_COLS = ["scenario", "RC", "penalty", "DS", "ext DS", "infractions"]


def scenario_rows(scen: dict) -> list[dict]:
    rows = []
    for name, m in scen.items():
        inf = ", ".join(f"{k} {v}" for k, v in m.get("infractions", {}).items()) or "-"
        rows.append({"scenario": name, "RC": _fmt(m["route_completion"], 1), "penalty": _fmt(m["infraction_penalty"], 3),
                     "DS": _fmt(m["driving_score"], 1), "ext DS": _fmt(m["extended_driving_score"], 1),
                     "infractions": inf})
    return rows


def mean_scenarios(runs) -> dict:
    """Per-scenario means over episodes (RC, penalty, DS, extended DS; infraction totals)."""
    out: dict[str, dict] = {}
    metas = [r.record.meta.get("scenarios") for r in runs]
    if not metas or not all(metas):
        return out
    for name in metas[0]:
        ms = [m[name] for m in metas]
        inf: dict[str, int] = {}
        for m in ms:
            for k, v in m.get("infractions", {}).items():
                inf[k] = inf.get(k, 0) + v
        out[name] = {k: float(sum(m[k] for m in ms) / len(ms)) for k in
                     ("route_completion", "infraction_penalty", "driving_score", "extended_driving_score")}
        out[name]["infractions"] = inf
    return out


def _save_poster(video: Path, png: Path, frames: int, fps: float) -> None:
    """Frame ``frames // 3`` of the video as a PNG: ffmpeg seeks to it (no decoding of the whole file)."""
    import imageio.v2 as imageio
    import imageio_ffmpeg
    import numpy as np

    k = max(0, frames // 3)
    # frame k is at k / fps; seeking a quarter frame before it makes it the first frame decoded
    gen = imageio_ffmpeg.read_frames(str(video), input_params=["-ss", f"{max(0.0, (k - 0.25) / fps):.4f}"])
    try:
        meta = next(gen)
        w, h = meta["size"]
        frame = np.frombuffer(next(gen), np.uint8).reshape(h, w, 3)
    finally:
        gen.close()
    from unicve_sim.io import atomic_path

    with atomic_path(png) as tmp:
        imageio.imwrite(tmp, frame)


# -- vehicle report ---------------------------------------------------------------------------------------
def cmd_vehicle_report(args) -> int:
    from unicve_sim.io import atomic_write_json
    from unicve_sim.vehicle_report import run_vehicle_report

    rep = run_vehicle_report()
    rows = [{"quantity": k, "value": (_fmt(v, 3) if isinstance(v, float) else v)} for k, v in rep.items()
            if not isinstance(v, dict)]
    print(_table(rows, ["quantity", "value"]))
    if args.json:
        atomic_write_json(args.json, rep)
        print(f"wrote {args.json}")
    return 0


# -- view -------------------------------------------------------------------------------------------------
def _view_arguments(s, drivers: str = "") -> None:
    from unicve_sim.render.meshcat_view import add_view_arguments

    add_view_arguments(s, drivers)


def _driver_names() -> list[str]:
    """The registered drivers, and the learned-policy form when the registry has one."""
    from agents.drivers import base

    prefix = getattr(base, "POLICY_PREFIX", None)
    return [*base.driver_names(), *([f"{prefix}PATH (a learned policy; policy+SOURCE:PATH reads pedestrian "
                                     f"intentions from SOURCE)"] if prefix else [])]


def cmd_view(args) -> int:
    from unicve_sim.render.meshcat_view import main_view

    if args.max_steps is not None and args.max_steps < 1:
        raise ValueError(f"--max-steps must be >= 1, got {args.max_steps}")
    if args.html_lidar_every < 0:
        raise ValueError(f"--html-lidar-every must be >= 0, got {args.html_lidar_every}")
    return main_view(args)


# -- plot -------------------------------------------------------------------------------------------------
def cmd_plot(args) -> int:
    from unicve_sim.render.plots import load_episode, plot_episode

    rec = load_episode(args.episode, args.index)
    out = args.out or str(Path(args.episode).with_suffix(".png"))
    plot_episode(rec, out, kinds=args.panels)
    print(f"wrote {out}")
    return 0


# -- delegated subcommands (modules that own their own argument parsing) ------------------------------------
def _delegate(module: str, func: str = "main") -> Callable:
    def run(args) -> int:
        mod = importlib.import_module(module)
        return int(getattr(mod, func)(args.rest) or 0)
    return run


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="unicve-sim", description="Autonomous minibus simulator (MuJoCo + dm_control).")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("list", help="list tasks with one-line descriptions")
    s.set_defaults(func=cmd_list)

    drivers = ", ".join(_driver_names())
    layouts = "chase (one chase camera) or mosaic (seven cameras, BEV with LiDAR, HUD)"

    s = sub.add_parser("run", help="run a driver on a task and print its metrics",
                       description="Run a driver on a task for one or more episodes and print their metrics. "
                                   "Episode k is seeded SEED + k: `--seed <its seed> --episodes 1` replays it "
                                   "alone.")
    s.add_argument("task", help="the task to drive (`unicve-sim list` names them)")
    s.add_argument("--driver", default="pure_pursuit", help=f"who drives: {drivers} (default: %(default)s)")
    s.add_argument("--seed", type=int, default=0,
                   help="seed of the first episode; episode k is seeded SEED + k (default: %(default)s)")
    s.add_argument("--episodes", type=int, default=1, help="how many episodes (default: %(default)s)")
    s.add_argument("--max-steps", type=int, default=None,
                   help="stop each episode after this many 0.1 s control steps (default: when it ends)")
    s.add_argument("--json", metavar="PATH",
                   help="write per-episode metrics, their seeds and the summary here (default: none)")
    s.add_argument("--video", metavar="PATH", help="write an mp4 of the first episode here (default: none)")
    s.add_argument("--layout", default="chase", choices=VIDEO_LAYOUTS,
                   help=f"video layout: {layouts} (default: %(default)s)")
    s.add_argument("--no-progress", action="store_true",
                   help="no progress bar (default: each episode's route completion, speed and ETA on stderr)")
    s.set_defaults(func=cmd_run)

    s = sub.add_parser("demo", help="render the main demo video and print its metrics",
                       description="Drive one episode, film it and print its metrics and where the wall time "
                                   "went; writes OUT/demo.mp4, OUT/demo_metrics.json and OUT/demo_frame.png.")
    s.add_argument("--out", default="out/demo", metavar="DIR", help="output directory (default: %(default)s)")
    s.add_argument("--task", default="bus_route", help="the task (default: %(default)s)")
    s.add_argument("--driver", default="expert", help=f"who drives: {drivers} (default: %(default)s)")
    s.add_argument("--seed", type=int, default=0, help="the episode's seed (default: %(default)s)")
    s.add_argument("--max-steps", type=int, default=None,
                   help="stop after this many 0.1 s control steps, for a quick look (default: the whole episode)")
    s.add_argument("--layout", default="mosaic", choices=VIDEO_LAYOUTS,
                   help=f"video layout: {layouts} (default: %(default)s)")
    s.set_defaults(func=cmd_demo)

    s = sub.add_parser("vehicle-report", help="measure the minibus: acceleration, braking, turning, roll")
    s.add_argument("--json", metavar="PATH", help="also write the measurements here (default: print only)")
    s.set_defaults(func=cmd_vehicle_report)

    s = sub.add_parser("view", help="live meshcat view of an episode (127.0.0.1) and/or an HTML replay",
                       description="Drive one episode in the live meshcat view, or (--html PATH) write it as a "
                                   "self-contained HTML replay and exit.")
    _view_arguments(s, drivers)
    s.set_defaults(func=cmd_view)

    s = sub.add_parser("plot", help="draw an episode's interaction profiles (the paper's Fig. 5 curves)")
    s.add_argument("episode", help="an episode JSON, or a `run --json` file")
    s.add_argument("--index", type=int, default=0, help="which episode of a run file (default: %(default)s)")
    s.add_argument("--out", metavar="PATH", help="image path (default: beside the JSON, .png)")
    s.add_argument("--panels", nargs="*", metavar="PANEL",
                   help="which panels: narrow_road lane_change left_turn crosswalk speed (default: those the "
                        "episode has data for)")
    s.set_defaults(func=cmd_plot)

    for name, module, help_ in DELEGATED:
        s = sub.add_parser(name, help=help_, add_help=False)
        s.add_argument("rest", nargs=argparse.REMAINDER)
        s.set_defaults(func=_delegate(module))
    return p


#: subcommands whose modules parse their own arguments (``unicve-sim NAME --help`` is theirs).
DELEGATED = [
    ("bench", "bench.run_all", "run the benchmark suite and print its tables and targets"),
    ("recognise", "agents.recognition.cli", "pedestrian action recognition (HGNN-MSTF): train | eval"),
    ("data", "agents.data.cli", "recorded driving datasets: `data collect --task T --out DIR` | info"),
    ("world-model", "agents.world_model.cli", "joint trajectory prediction world model (JTPWM): train | eval | plot"),
    ("train", "agents.scripts.train", "train a driving policy with torchrl: --algo unicve | sac | bc"),
    ("evaluate", "agents.scripts.evaluate", "drivers on held-out seeds of the five scenario tasks and bus_route"),
    ("skeletons", "unicve_sim.cli_skeletons", "skeleton datasets: `skeletons generate --out DIR --samples N`"),
]


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    delegated = {name: module for name, module, _ in DELEGATED}
    if argv and argv[0] in delegated:  # the module owns its arguments, --help included
        try:
            return int(importlib.import_module(delegated[argv[0]]).main(argv[1:]) or 0)
        except (KeyError, ValueError, OSError) as e:
            print(f"unicve-sim: error: {e}", file=sys.stderr)
            return 2
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command == "run" and args.episodes < 1:
        parser.error(f"--episodes must be >= 1, got {args.episodes}")
    try:
        return args.func(args)
    except (KeyError, ValueError, OSError) as e:  # bad names, actions, paths: one clear line, no traceback
        msg = e.args[0] if isinstance(e, KeyError) and e.args else str(e)
        print(f"unicve-sim: error: {msg}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
