"""Seven-camera rendering throughput: the tiled CameraRenderer against per-camera mujoco.Renderer loops.

Scene: the synthetic box town of ``bench.scenes`` (~200 buildings, 10 cars, 6 multi-capsule
pedestrians, kerbs, poles, cones, an infinite road plane) with a sun light and the bus's default
seven-camera rig on the ego box. Each measured "set" renders all seven cameras in one mode from a new
state (the ego moves 0.5 m between sets, outside the timed region).

Columns, all in the same run on the same scene:
  naive       one mujoco.Renderer, seven update_scene + render calls a set, the model as authored
              (MuJoCo defaults: 4x multisampling, 4096 shadow map, fine tessellation);
  tuned       the same loop on a copy with shadows and multisampling off (offsamples 0, shadowsize 0);
  tuned+q     ... and also the sensor tessellation of CameraRenderer (box faces as one quad, 12 slices,
              the infinite plane drawn as a coarse finite one);
  ours        CameraRenderer: one context, one tiled framebuffer, one scene update, per-view frustum
              culling, one read-back per pass.

The columns are timed round-robin on the same states, so load from other processes on a shared
machine lands on all of them alike; each cell is the median over the timed sets.

Run from the repository root:  .venv/bin/python -m bench.bench_cameras --json out/bench/cameras.json
(``--quick``: 320x240 RGB only, 5 sets, for a seconds-long smoke run).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import argparse
import contextlib
import copy
import platform
import statistics
import sys
import time
from collections.abc import Callable
from typing import Any

import mujoco
import numpy as np
from dm_control import mjcf

from bench.harness import machine_info, target
from bench.scenes import bench_scene
from unicve_sim.io import atomic_write_json
from unicve_sim.sensors.camera_renderer import CameraRenderer, RenderQuality, semantic_table
from unicve_sim.sensors.cameras import attach_cameras, default_camera_rig

SIZES = ((160, 120), (320, 240), (640, 480))
MODES = ("rgb", "depth", "segmentation")
TARGET = {"size": (320, 240), "mode": "rgb", "sets_per_s": 20.0}
COLUMNS = ("naive", "tuned", "tuned+q", "ours")


def build_physics(seed: int) -> tuple[mjcf.Physics, dict[str, Any]]:
    scene = bench_scene(np.random.default_rng(seed))
    root = mjcf.from_xml_string(scene.xml)
    root.worldbody.add("light", name="sun", directional=True, dir=(-0.3, -0.2, -1.0), diffuse=(0.7, 0.7, 0.7),
                       castshadow=False)
    getattr(root.visual, "global").offwidth = 640
    getattr(root.visual, "global").offheight = 480
    attach_cameras(root.find("body", scene.ego_body), default_camera_rig())
    physics = mjcf.Physics.from_mjcf_model(root)
    physics.forward()
    info = {"seed": seed, "ngeom": int(physics.model.ngeom), "n_buildings": scene.n_buildings,
            "n_cars": len(scene.car_bodies), "n_pedestrians": len(scene.pedestrian_bodies),
            "ego_body": scene.ego_body}
    return physics, info


def _move_ego(physics: mjcf.Physics, body: str, k: int) -> None:
    model, data = physics.model.ptr, physics.data.ptr
    adr = model.jnt_qposadr[model.body(body).jntadr[0]]
    data.qpos[adr] = 0.5 * (k % 40)
    mujoco.mj_forward(model, data)


def _time_interleaved(render_sets: dict[str, Callable[[], Any]], physics: mjcf.Physics, body: str,
                      n_sets: int) -> dict[str, list[float]]:
    """Time every column on the same states, round-robin, so load from other processes hits all alike."""
    names = list(render_sets)
    for k in range(2):  # warm-up: first frames compile shaders and upload display lists
        _move_ego(physics, body, k)
        for n in names:
            render_sets[n]()
    times: dict[str, list[float]] = {n: [] for n in names}
    for k in range(n_sets):
        _move_ego(physics, body, k)
        order = names[k % len(names):] + names[:k % len(names)]
        for n in order:
            t0 = time.perf_counter()
            render_sets[n]()
            times[n].append(time.perf_counter() - t0)
    return times


def _naive_model(model: mujoco.MjModel, column: str) -> mujoco.MjModel:
    if column == "naive":
        return model
    m = copy.copy(model)
    m.vis.quality.shadowsize = 0
    m.vis.quality.offsamples = 0
    if column == "tuned+q":
        q = RenderQuality()
        m.vis.quality.numquads, m.vis.quality.numslices, m.vis.quality.numstacks = (q.numquads, q.numslices,
                                                                                     q.numstacks)
        planes = np.flatnonzero(m.geom_type == mujoco.mjtGeom.mjGEOM_PLANE)
        size = m.geom_size[planes]
        size[:, :2] = np.where(size[:, :2] > 0, size[:, :2], q.plane_extent)
        size[:, 2] = np.maximum(size[:, 2], q.plane_grid)
        m.geom_size[planes] = size
    return m


def naive_set(physics, column: str, size, mode: str, stack: contextlib.ExitStack) -> Callable[[], Any]:
    """One set of the per-camera mujoco.Renderer loop for ``column`` (see the module docstring)."""
    model = _naive_model(physics.model.ptr, column)
    data = physics.data.ptr
    w, h = size
    names = [s.name for s in default_camera_rig()]
    opt = mujoco.MjvOption()
    opt.geomgroup[:] = (1, 1, 1, 1, 0, 0)
    opt.sitegroup[:] = 0
    table = semantic_table(model)
    geom_type = int(mujoco.mjtObj.mjOBJ_GEOM)
    r = stack.enter_context(mujoco.Renderer(model, h, w))
    if mode == "depth":
        r.enable_depth_rendering()
    elif mode == "segmentation":
        r.enable_segmentation_rendering()

    def render_set():
        out = {}
        for n in names:
            r.update_scene(data, n, opt)
            img = r.render()
            if mode == "segmentation":  # the same per-pixel class the tiled renderer returns
                ids = np.where(img[..., 1] == geom_type, img[..., 0], -1)
                img = table.take(ids)
            out[n] = img
        return out

    return render_set


def ours_set(physics, size, mode: str, stack: contextlib.ExitStack) -> Callable[[], Any]:
    r = stack.enter_context(CameraRenderer(physics, default_camera_rig(*size), modes=(mode,)))
    return lambda: r.render(physics)


def _gl_renderer_string() -> str:
    try:
        from OpenGL import GL

        ctx = mujoco.GLContext(16, 16)
        ctx.make_current()
        s = GL.glGetString(GL.GL_RENDERER).decode() + " / " + GL.glGetString(GL.GL_VERSION).decode()
        ctx.free()
        return s
    except Exception as e:  # noqa: BLE001 - diagnostic only
        return f"unknown ({type(e).__name__})"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", default=None, help="where to write the JSON results")
    ap.add_argument("--quick", action="store_true", help="320x240 RGB only, 5 sets (smoke run)")
    ap.add_argument("--sets", type=int, default=15, help="timed sets per measurement (default 15)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sizes", default="160x120,320x240,640x480")
    ap.add_argument("--modes", default=",".join(MODES))
    ap.add_argument("--columns", default=",".join(COLUMNS))
    args = ap.parse_args(argv)
    if args.sets < 1:
        raise ValueError(f"--sets must be >= 1, got {args.sets}")
    if args.quick:
        args.sets, args.sizes, args.modes = 5, "320x240", "rgb"
    sizes = [tuple(int(v) for v in s.split("x")) for s in args.sizes.split(",")]
    modes = args.modes.split(",")
    columns = args.columns.split(",")
    for m in modes:
        if m not in MODES:
            raise ValueError(f"unknown mode {m!r}; expected {MODES}")
    for c in columns:
        if c not in COLUMNS:
            raise ValueError(f"unknown column {c!r}; expected {COLUMNS}")

    physics, scene_info = build_physics(args.seed)
    body = scene_info["ego_body"]
    load_start = os.getloadavg()
    results = []
    for size in sizes:
        for mode in modes:
            row: dict[str, Any] = {"width": size[0], "height": size[1], "mode": mode}
            with contextlib.ExitStack() as stack:
                sets = {c: ours_set(physics, size, mode, stack) if c == "ours"
                        else naive_set(physics, c, size, mode, stack) for c in columns}
                timed = _time_interleaved(sets, physics, body, args.sets)
            for col, times in timed.items():
                row[col] = {"median_sets_per_s": 1.0 / statistics.median(times),
                            "mean_sets_per_s": len(times) / sum(times),
                            "median_ms_per_set": 1e3 * statistics.median(times)}
            results.append(row)
            print(_row_line(row, columns), file=sys.stderr, flush=True)
    load_end = os.getloadavg()

    target_row = next((r for r in results if (r["width"], r["height"]) == TARGET["size"]
                       and r["mode"] == TARGET["mode"] and "ours" in r), None)
    target_met = None if target_row is None else target_row["ours"]["median_sets_per_s"] >= TARGET["sets_per_s"]
    import dm_control

    machine = machine_info()
    machine.update(gl_renderer=_gl_renderer_string(), loadavg_start=load_start, loadavg_end=load_end)
    targets = []
    if target_row is not None:
        targets.append(target(f"7 cameras {TARGET['size'][0]}x{TARGET['size'][1]} RGB sets/s",
                              target_row["ours"]["median_sets_per_s"], ">=", TARGET["sets_per_s"]))
    report = {
        "benchmark": "seven-camera render throughput (sets/s, one set = all 7 cameras)",
        "machine": machine,
        "versions": {"python": platform.python_version(), "mujoco": mujoco.__version__,
                     "dm_control": getattr(dm_control, "__version__", "unknown"), "numpy": np.__version__},
        "targets": targets,
        "config": {"scene": scene_info, "sets_per_measurement": args.sets, "warmup_sets": 2,
                   "timing": "round-robin over columns, same states, median per cell",
                   "rig": [{"name": s.name, "fovy_deg": s.fovy_deg} for s in default_camera_rig()],
                   "render_quality": RenderQuality().__dict__, "columns": list(columns),
                   "MUJOCO_GL": os.environ.get("MUJOCO_GL")},
        "target": {**TARGET, "met": target_met,
                   "measured_sets_per_s": None if target_row is None else target_row["ours"]["median_sets_per_s"]},
        "results": results,
    }
    print(markdown_table(results, columns))
    if target_row is not None:
        print(f"\nTarget: 7 cameras at {TARGET['size'][0]}x{TARGET['size'][1]} RGB >= {TARGET['sets_per_s']:.0f} "
              f"sets/s: {'MET' if target_met else 'NOT MET'} "
              f"({target_row['ours']['median_sets_per_s']:.1f} sets/s).")
    print(f"Load average during the run: {load_start[0]:.2f} -> {load_end[0]:.2f} (shared machine).")
    if args.json:
        atomic_write_json(args.json, report)
        print(f"wrote {args.json}")
    return 0


def _row_line(row: dict[str, Any], columns) -> str:
    cells = " ".join(f"{c}={row[c]['median_sets_per_s']:.1f}" for c in columns)
    return f"{row['width']}x{row['height']} {row['mode']}: {cells}"


def markdown_table(results: list[dict[str, Any]], columns) -> str:
    head = "| resolution | mode | " + " | ".join(f"{c} sets/s" for c in columns)
    speed = "tuned" in columns and "ours" in columns
    if speed:
        head += " | ours / tuned"
    lines = [head + " |", "|" + "---|" * (2 + len(columns) + int(speed))]
    for r in results:
        cells = [f"{r[c]['median_sets_per_s']:.1f}" for c in columns]
        line = f"| {r['width']}x{r['height']} | {r['mode']} | " + " | ".join(cells)
        if speed:
            line += f" | {r['ours']['median_sets_per_s'] / r['tuned']['median_sets_per_s']:.1f}x"
        lines.append(line + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
