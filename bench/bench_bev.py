"""BEV raster cost per step, and what the video and the 3D view cost per frame.

Scene: the town of ``free_drive`` (seed 0) with the bus 30 control steps into the route; a real scan of
the six default LiDARs from there (every return, all units) and 10 cars + 6 pedestrians drawn from a
seeded Generator in the lanes around the bus (the task itself has no actors; the raster only reads
their poses and sizes). Rows:

  map build       rasterising the road network once into the world-frame grid (per network);
  static          map layers and stop-line states only;
  + actors        ... and the 16 actor boxes;
  + lidar         ... and the LiDAR occupancy / height channels from the scan (the full raster);
  mosaic panel    the full raster at the mosaic's BEV size (0.4 m cells, 64 m x 144 m);
  mosaic frame    one mosaic video frame: seven camera tiles, LiDAR scan, BEV panel, HUD, composition;
  meshcat frame   one live-view update: LiDAR scan and the per-frame transforms/objects (built, not sent).

Target: the default raster (0.5 m cells, 128 x 128) with LiDAR and actors in < 3 ms on one core.

Run from the repository root:  .venv/bin/python -m bench.bench_bev --json out/bench/bev.json
(``--quick``: fewer repetitions, no mosaic/meshcat rows).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import argparse
import sys
from typing import Any

import numpy as np

from bench.harness import machine_info, markdown_table, target, time_calls
from unicve_sim.constants import Semantic
from unicve_sim.io import atomic_write_json

TARGET_MS = 3.0


def _actors(world, rng: np.random.Generator, n_cars: int = 10, n_peds: int = 6):
    """Cars in the lanes within 40 m of the bus, pedestrians on the kerbs within 20 m (world frame)."""
    x, y, yaw = world.ego_pose
    c, s = np.cos(yaw), np.sin(yaw)
    ex = np.concatenate([rng.uniform(-40, 40, n_cars), rng.uniform(-20, 20, n_peds)])
    ey = np.concatenate([rng.choice([-5.25, -1.75, 1.75, 5.25], n_cars), rng.choice([-8.0, 8.0], n_peds)])
    pose = np.column_stack([x + c * ex - s * ey, y + s * ex + c * ey, yaw + rng.uniform(-0.2, 0.2, ex.size)])
    size = np.vstack([np.tile([4.5, 1.8], (n_cars, 1)), np.tile([0.5, 0.5], (n_peds, 1))])
    kind = np.array([Semantic.VEHICLE] * n_cars + [Semantic.PEDESTRIAN] * n_peds, np.int8)
    return pose, size, kind


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", default=None, help="where to write the JSON results")
    ap.add_argument("--quick", action="store_true", help="few repetitions, raster rows only (smoke run)")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--calls", type=int, default=100, help="raster calls per timed repetition")
    ap.add_argument("--frames", type=int, default=10, help="frames per timed repetition (mosaic, meshcat)")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    repeats, calls = (2, 20) if a.quick else (a.repeats, a.calls)

    import tasks
    from agents.drivers import make_driver
    from unicve_sim.sensors.bev import BevMap, BevRasterizer, BevSpec
    from unicve_sim.sensors.lidar import LidarSuite

    env = tasks.load("free_drive", seed=a.seed)
    driver = make_driver("pure_pursuit")
    ts = env.reset()
    driver.reset(env)
    for _ in range(30):
        ts = env.step(driver.act(ts))
    task = env.task
    world = task.world
    suite = LidarSuite("minibus/chassis", np.random.default_rng(a.seed))
    scans = suite.scan(env.physics)
    points = np.concatenate([s.points for s in scans.values()])
    pose, size, kind = _actors(world, np.random.default_rng(a.seed))
    groups, states = world.signal_groups, world.signal_states

    rows: list[dict[str, Any]] = []
    t_map = time_calls(lambda: BevMap(task.network), calls=1, repeats=1 if a.quick else 3, warmup=0)
    rows.append({"case": "map build", "cells": "-", "points": 0, "actors": 0, "ms": 1e3 * t_map.median,
                 "min_ms": 1e3 * t_map.minimum, "iqr_ms": 1e3 * t_map.iqr})
    default = BevRasterizer(task.network, BevSpec())
    panel = BevRasterizer(task.network, BevSpec(cell_m=0.4, length_m=144.0, width_m=64.0, ego_from_bottom=0.3))
    out = np.zeros(default.shape, np.float32)
    cases = [
        ("static", default, {}),
        ("+ actors", default, {"actor_pose": pose, "actor_size": size, "actor_kind": kind}),
        ("+ lidar", default, {"actor_pose": pose, "actor_size": size, "actor_kind": kind, "points": points}),
        ("mosaic panel", panel, {"actor_pose": pose, "actor_size": size, "actor_kind": kind, "points": points}),
    ]
    full_ms = None
    for name, bev, kw in cases:
        buf = out if bev is default else None

        def call(bev=bev, kw=kw, buf=buf):
            bev(world.ego_pose, signal_groups=groups, signal_states=states, out=buf, **kw)

        t = time_calls(call, calls=calls, repeats=repeats)
        h, w = bev.spec.shape
        rows.append({"case": name, "cells": f"{h}x{w}", "points": len(kw.get("points", ())),
                     "actors": len(kw.get("actor_pose", ())), "ms": 1e3 * t.median, "min_ms": 1e3 * t.minimum,
                     "iqr_ms": 1e3 * t.iqr})
        if name == "+ lidar":
            full_ms = 1e3 * t.median
    detail: dict[str, Any] = {}
    if not a.quick:
        from unicve_sim.render.mosaic import MosaicRenderer
        from unicve_sim.render.scene import EpisodeView, ViewConfig

        mosaic = MosaicRenderer(env, driver=driver)
        parts: list[dict[str, float]] = []

        def mosaic_frame():
            mosaic.frame()
            parts.append(dict(mosaic.timings))

        t = time_calls(mosaic_frame, calls=a.frames, repeats=3)
        mosaic.close()
        w, h = mosaic.config.frame_size
        rows.append({"case": "mosaic frame", "cells": f"{w}x{h} px", "points": len(points), "actors": 0,
                     "ms": 1e3 * t.median, "min_ms": 1e3 * t.minimum, "iqr_ms": 1e3 * t.iqr})
        detail["mosaic_parts_ms_median"] = {k: float(np.median([p[k] for p in parts])) for k in parts[0]}
        view = EpisodeView(env, ViewConfig())
        t = time_calls(lambda: view.frame(driver), calls=a.frames, repeats=3)
        n_paths = len(view.scene.body_paths)
        rows.append({"case": "meshcat frame", "cells": f"{n_paths} bodies", "points": len(points), "actors": 0,
                     "ms": 1e3 * t.median, "min_ms": 1e3 * t.minimum, "iqr_ms": 1e3 * t.iqr})
        t = time_calls(lambda: view.scene.update(env.physics, driver), calls=a.frames, repeats=3)
        rows.append({"case": "meshcat frame, no lidar", "cells": f"{n_paths} bodies", "points": 0, "actors": 0,
                     "ms": 1e3 * t.median, "min_ms": 1e3 * t.minimum, "iqr_ms": 1e3 * t.iqr})
    env.close()
    cols = ["case", "cells", "points", "actors", "ms", "min_ms", "iqr_ms"]
    print(markdown_table(rows, cols))
    if detail:
        print("\nmosaic frame parts (median ms): " +
              ", ".join(f"{k} {v:.1f}" for k, v in detail["mosaic_parts_ms_median"].items()))
    targets = [target("BEV 128x128, 16 actors + LiDAR (ms)", full_ms, "<=", TARGET_MS)]
    print()
    print(markdown_table(targets, ["target", "measured", "bar", "met"]))
    m = machine_info()
    print(f"\nCPU: {m['cpu']}, {m['cores']} cores ({m['cores_usable']} usable)")
    if a.json:
        atomic_write_json(a.json, {"machine": m, "rows": rows, "targets": targets, "quick": a.quick,
                                   "config": vars(a), **detail})
        print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
