"""Cost per step against the number of actors: 0-40 NPC cars, 0-24 articulated pedestrians.

The crowd task (the passenger route with N background cars and M walking pedestrians, driven by the
expert) is timed at each size as in ``bench_env``, with every actor simulated (MuJoCo sleeping and the
pedestrians' far-away dormancy off, so the cost is per actor, not per moving actor): the full environment step (CPU and wall time) beside
the raw ``mj_step`` replay of the same stretch, so the Python share and MuJoCo's share are separate
curves. Per-actor cost is the least-squares slope of each curve over the sizes > 0 (the first car also turns
the traffic controller on: a fixed cost); growth is linear when the marginal cost per actor between the
two largest sizes is within 1.5x of that between the two smallest sizes > 0 (an O(N^2) loop doubles it). The curves are plotted to ``docs/bench/scaling.png``.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bench.bench_env import bench_task, crowd_name
from bench.harness import machine_info, markdown_table, single_thread_env, target
from unicve_sim.sleep import SleepConfig

CARS = (0, 10, 20, 40)
PEDESTRIANS = (0, 6, 12, 24)
#: marginal cost per actor, upper half over lower half of a sweep, above which growth is not linear
LINEAR_BAR = 1.5
PLOT = Path(__file__).resolve().parent.parent / "docs" / "bench" / "scaling.png"


def sweep(kind: str, sizes: Sequence[int], steps: int, repeats: int) -> list[dict[str, Any]]:
    rows = []
    for n in sizes:
        cars, peds = (n, 0) if kind == "cars" else (0, n)
        print(f"  {cars} cars, {peds} pedestrians ...", flush=True)
        # every actor simulated all the time (no sleeping, no far-away dormancy): the sweep measures what
        # an actor costs, not how many happen to stand at a red light in the timed stretch
        r = bench_task(crowd_name(cars, peds), steps, repeats, {"pedestrian_physics_radius_m": float("inf"),
                                                               "sleep": SleepConfig(enabled=False)})
        r.update(sweep=kind, n=n, cars=cars, pedestrians=peds,
                 physics_ms_per_step=r["env_step_ms"] - r["python_ms_per_step"])
        rows.append(r)
    return rows


def growth(rows: Sequence[dict[str, Any]], key: str) -> dict[str, float]:
    """Slope (ms per actor per step) of ``key`` against n (least squares over the sizes > 0: turning
    traffic on at all is a fixed cost, not growth), and the marginal cost per actor between the last two
    sizes over that between the first two sizes > 0 (about 1 when linear, 2 or more when quadratic)."""
    n = np.array([r["n"] for r in rows], float)
    y = np.array([r[key] for r in rows], float)
    pos = n > 0
    if pos.sum() < 3:  # too few sizes to separate the fixed cost: fit them all
        pos = np.ones(len(n), bool)
    n, y = n[pos], y[pos]
    slope, icpt = np.polyfit(n, y, 1)
    lo = (y[1] - y[0]) / max(n[1] - n[0], 1e-9)
    hi = (y[-1] - y[-2]) / max(n[-1] - n[-2], 1e-9)
    tiny = 1e-3  # ms per actor: below this a marginal cost is noise
    ratio = hi / lo if lo > tiny else (1.0 if hi <= tiny else float("inf"))
    return {"slope_ms_per_actor": float(slope), "intercept_ms": float(icpt), "marginal_low_ms": float(lo),
            "marginal_high_ms": float(hi), "marginal_ratio": float(ratio)}


def plot(res: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, kind, label in ((axes[0], "cars", "NPC cars (no pedestrians)"),
                            (axes[1], "pedestrians", "articulated pedestrians (no cars)")):
        rows = res["sweeps"][kind]
        n = np.array([r["n"] for r in rows])
        for key, name, style in (("env_step_ms", "full env step", "o-"),
                                 ("physics_ms_per_step", "raw MuJoCo (20 substeps)", "s--"),
                                 ("python_ms_per_step", "Python (env - physics)", "^:")):
            y = np.array([r[key] for r in rows])
            ax.plot(n, y, style, label=name)
            g = res["growth"][kind][key]
            nf = n[n > 0] if (n > 0).sum() >= 3 else n
            ax.plot(nf, g["intercept_ms"] + g["slope_ms_per_actor"] * nf, color="0.6", lw=0.8)
        ax.axhline(100.0 / 50.0, color="r", lw=0.8, ls="-.", label="50 sim s / wall s (2 ms)")
        ax.set_xlabel(label)
        ax.set_ylabel("CPU ms per 0.1 s control step")
        ax.set_xticks(n)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    m = res["machine"]
    fig.suptitle(f"unicve-sim cost per step vs actors (crowd task, expert driver, one core: {m['cpu']})",
                 fontsize=10)
    fig.tight_layout()
    from unicve_sim.io import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def run(cars: Sequence[int] = CARS, pedestrians: Sequence[int] = PEDESTRIANS, steps: int = 200, repeats: int = 7,
        plot_path: Path | None = PLOT) -> dict[str, Any]:
    single_thread_env()
    sweeps = {"cars": sweep("cars", cars, steps, repeats), "pedestrians": sweep("pedestrians", pedestrians, steps,
                                                                               repeats)}
    keys = ("env_step_ms", "physics_ms_per_step", "python_ms_per_step")
    grow = {k: {key: growth(rows, key) for key in keys} for k, rows in sweeps.items()}
    targets = []
    for kind, noun in (("cars", "car"), ("pedestrians", "pedestrian")):
        # the total is judged; its Python and MuJoCo shares (a difference of two noisy timings) are shown
        targets.append(target(f"env step growth per {noun}: marginal cost at the largest / smallest sizes",
                              grow[kind]["env_step_ms"]["marginal_ratio"], "<=", LINEAR_BAR, "x"))
    res = {"machine": machine_info(), "load_average": list(os.getloadavg()),
           "config": {"cars": list(cars), "pedestrians": list(pedestrians), "steps": steps, "repeats": repeats,
                      "task": "crowd (passenger route, background cars on the arterials, pedestrians on sidewalks)",
                      "driver": "expert", "clock": "thread CPU time"},
           "sweeps": sweeps, "growth": grow, "targets": targets}
    if plot_path is not None:
        plot(res, plot_path)
        res["plot"] = str(plot_path)
    return res


def print_report(res: dict[str, Any]) -> None:
    m = res["machine"]
    print(f"CPU: {m['cpu']}; load average {', '.join(f'{x:.1f}' for x in res['load_average'])}; "
          f"clock: {res['config']['clock']}\n")
    cols = ["cars", "pedestrians", "nv", "env_step_ms", "physics_ms_per_step", "python_ms_per_step",
            "raw_substep_us", "sim_s_per_wall_s", "overhead_ratio"]
    print(markdown_table(res["sweeps"]["cars"] + res["sweeps"]["pedestrians"], cols))
    print()
    rows = [{"actors": k, "curve": key, **v} for k, g in res["growth"].items() for key, v in g.items()]
    print(markdown_table(rows, ["actors", "curve", "slope_ms_per_actor", "marginal_low_ms", "marginal_high_ms",
                                "marginal_ratio"]))
    print()
    print(markdown_table(res["targets"], ["target", "measured", "bar", "met"]))
    if "plot" in res:
        print(f"\nplot: {res['plot']}")


def main(argv: Sequence[str] | None = None) -> int:
    from unicve_sim.io import atomic_write_json

    p = argparse.ArgumentParser(prog="bench_scaling", description=__doc__)
    p.add_argument("--cars", type=int, nargs="*", default=list(CARS))
    p.add_argument("--pedestrians", type=int, nargs="*", default=list(PEDESTRIANS))
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--repeats", type=int, default=7)
    p.add_argument("--plot", default=str(PLOT), help="where the curve goes ('' : no plot)")
    p.add_argument("--quick", action="store_true", help="seconds-long smoke run (tiny sizes, no plot)")
    p.add_argument("--json")
    a = p.parse_args(argv)
    if a.quick:
        res = run((0, 1, 2, 3), (0, 1, 2), steps=5, repeats=1, plot_path=None)
        res["quick"] = True
    else:
        res = run(a.cars, a.pedestrians, a.steps, a.repeats, Path(a.plot) if a.plot else None)
    print_report(res)
    if a.json:
        atomic_write_json(a.json, res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
