"""LiDAR benchmark: the six-unit default scan, Embree backend against ``mj_multiRay``, same scene, same rays.

Each repeat moves the cars, pedestrians and the bus (kinematics recomputed, not timed), then times one
full scan of each backend on that same state: ray casting, semantics, noise, dropout and ego-frame point
clouds included. Agreement is measured on noise-free scans of one state. By default the process pins
itself to one CPU first (Embree's TBB workers and OpenBLAS then see one core), so the numbers are
single-core numbers.

    .venv/bin/python -m bench.bench_lidar --json out/bench/lidar.json
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

import numpy as np

from bench.harness import machine_info

TARGET_MS = 33.0


def _threads() -> int:
    try:
        return len(os.listdir("/proc/self/task"))
    except OSError:
        return -1


def _stats(ms: list[float]) -> dict[str, float]:
    a = np.asarray(ms)
    return {"ms_per_scan_median": float(np.median(a)), "ms_per_scan_mean": float(a.mean()),
            "ms_per_scan_p90": float(np.percentile(a, 90)), "ms_per_scan_min": float(a.min())}


def _move_world(physics, scene, step: int, rng: np.random.Generator) -> None:
    """Drive cars along their lanes, shuffle pedestrians and creep the bus forward; then kinematics."""
    import mujoco

    model, data = physics.model.ptr, physics.data.ptr

    def qadr(body: str) -> int:
        bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
        return int(model.jnt_qposadr[model.body_jntadr[bid]])

    for name in scene.car_bodies:
        a = qadr(name)
        heading = 1.0 if data.qpos[a + 1] < 0 else -1.0
        data.qpos[a] += heading * 1.0
    for name in scene.pedestrian_bodies:
        a = qadr(name)
        data.qpos[a:a + 2] += rng.normal(0.0, 0.1, size=2)
    data.qpos[qadr(scene.ego_body)] = 0.5 * step
    mujoco.mj_kinematics(model, data)


def _agreement(fast: dict, ref: dict) -> dict[str, float]:
    same_hit = total = 0
    diffs, same_label, per_unit = [], [], {}
    for name, a in fast.items():
        b = ref[name]
        both = a.hit & b.hit
        d = np.abs(a.ranges[both] - b.ranges[both]).astype(np.float64)
        s = a.semantic[both] == b.semantic[both]
        same_hit += int(np.sum(a.hit == b.hit))
        total += a.hit.size
        diffs.append(d)
        same_label.append(s)
        per_unit[name] = {"same_hit_fraction": float(np.mean(a.hit == b.hit)),
                          "within_1cm_fraction": float(np.mean(d < 0.01)) if len(d) else 1.0}
    d = np.concatenate(diffs)
    s = np.concatenate(same_label)
    return {"rays": total, "both_hit": len(d), "same_hit_fraction": same_hit / total,
            "within_1cm_fraction": float(np.mean(d < 0.01)), "abs_diff_median_m": float(np.median(d)),
            "abs_diff_p99_m": float(np.percentile(d, 99)), "abs_diff_p999_m": float(np.percentile(d, 99.9)),
            "abs_diff_max_m": float(d.max()), "same_label_fraction": float(np.mean(s)), "per_unit": per_unit}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", required=True, help="where to write the JSON report")
    parser.add_argument("--repeats", type=int, default=30, help="timed scans per backend")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--buildings", type=int, default=200)
    parser.add_argument("--cars", type=int, default=10)
    parser.add_argument("--pedestrians", type=int, default=6)
    parser.add_argument("--cpu", type=int, default=0, help="CPU to pin the process to (one core)")
    parser.add_argument("--no-pin", action="store_true", help="leave the CPU affinity alone")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        raise ValueError(f"--repeats must be at least 1, got {args.repeats}")

    pinned = None
    if not args.no_pin:
        os.sched_setaffinity(0, {args.cpu})
        pinned = args.cpu
    from dm_control import mujoco as dm_mujoco

    from bench.scenes import bench_scene
    from unicve_sim.io import atomic_write_json
    from unicve_sim.sensors.lidar import LidarSuite, default_lidar_suite

    rng = np.random.default_rng(args.seed)
    scene = bench_scene(rng, n_buildings=args.buildings, n_cars=args.cars, n_pedestrians=args.pedestrians)
    physics = dm_mujoco.Physics.from_xml_string(scene.xml)
    physics.forward()
    specs = default_lidar_suite()
    suites, build_ms = {}, {}
    for backend in ("embree", "mj_multiRay"):
        suite = LidarSuite(scene.ego_body, np.random.default_rng(args.seed), specs, backend=backend)
        t0 = time.perf_counter()
        suite.caster(physics)
        build_ms[backend] = 1e3 * (time.perf_counter() - t0)
        suite.scan(physics)  # warm-up
        suites[backend] = suite
    caster = suites["embree"].caster(physics)

    # Agreement: noise-free scans of the first state.
    clean = [dataclasses.replace(s, noise_std=0.0, dropout=0.0) for s in specs]
    clean_scans = {b: LidarSuite(scene.ego_body, np.random.default_rng(0), clean, backend=b).scan(physics)
                   for b in suites}
    agreement = _agreement(clean_scans["embree"], clean_scans["mj_multiRay"])

    times = {b: [] for b in suites}
    phases: dict[str, list[float]] = {}
    move_rng = np.random.default_rng(args.seed + 1)
    for step in range(args.repeats):
        _move_world(physics, scene, step, move_rng)
        for backend, suite in suites.items():
            t0 = time.perf_counter()
            suite.scan(physics)
            times[backend].append(1e3 * (time.perf_counter() - t0))
            if backend == "embree":
                for k, v in caster.timings.items():
                    phases.setdefault(k, []).append(1e3 * v if k != "dynamic_rays" else v)
    n_rays = suites["embree"].n_rays
    backends = {}
    for backend, ms in times.items():
        st = _stats(ms)
        st["rays_per_s"] = n_rays / (st["ms_per_scan_median"] * 1e-3)
        st["build_ms"] = build_ms[backend]
        backends[backend] = st
    model = physics.model.ptr
    machine = machine_info()
    report = {
        "benchmark": "lidar six-unit scan",
        "n_rays": n_rays,
        "target_ms": TARGET_MS,
        "target_met": backends["embree"]["ms_per_scan_median"] <= TARGET_MS,
        "speedup": backends["mj_multiRay"]["ms_per_scan_median"] / backends["embree"]["ms_per_scan_median"],
        "backends": backends,
        "embree_phases_ms_median": {k: float(np.median(v)) for k, v in phases.items()},
        "agreement": agreement,
        "machine": {**machine, "cpu_model": machine["cpu"], "cpu_count": machine["cores"],
                    "cpus_used": sorted(os.sched_getaffinity(0)), "pinned_cpu": pinned,
                    "threads_after_run": _threads(), "load_average": list(os.getloadavg())},
        "versions": machine["versions"],
        "config": {"seed": args.seed, "repeats": args.repeats, "ngeom": int(model.ngeom),
                   "buildings": scene.n_buildings, "cars": len(scene.car_bodies),
                   "pedestrians": len(scene.pedestrian_bodies),
                   "static_triangles": caster.static_triangles, "dynamic_triangles": caster.dynamic_triangles,
                   "units": [dataclasses.asdict(s) for s in specs],
                   "argv": sys.argv if argv is None else argv},
    }
    atomic_write_json(args.json, report)
    print(_markdown(report))
    return report


def _markdown(r: dict) -> str:
    b = r["backends"]
    a = r["agreement"]
    m = r["machine"]
    core = f"pinned to CPU {m['pinned_cpu']}" if m["pinned_cpu"] is not None else f"CPUs {m['cpus_used']}"
    lines = [
        (f"LiDAR six-unit scan, {r['n_rays']} rays, {r['config']['ngeom']} geoms "
         f"({r['config']['buildings']} buildings, {r['config']['cars']} cars, {r['config']['pedestrians']} "
         f"pedestrians); {m['cpu_model']}, {core}; {r['config']['repeats']} scans"),
        "",
        "| backend | ms/scan median | mean | p90 | min | Mrays/s | build ms |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, s in b.items():
        lines.append(f"| {name} | {s['ms_per_scan_median']:.1f} | {s['ms_per_scan_mean']:.1f} | "
                     f"{s['ms_per_scan_p90']:.1f} | {s['ms_per_scan_min']:.1f} | "
                     f"{s['rays_per_s'] / 1e6:.2f} | "
                     f"{s['build_ms']:.1f} |")
    ph = ", ".join(f"{k} {v:.2f}" if k != "dynamic_rays" else f"{k} {v:.0f}"
                   for k, v in r["embree_phases_ms_median"].items())
    lines += [
        "",
        f"Embree phases (ms, median): {ph}",
        (f"Target <= {r['target_ms']:.0f} ms per scan: {'MET' if r['target_met'] else 'NOT MET'} "
         f"(speed-up x{r['speedup']:.1f})"),
        "",
        "| agreement (noise-free) | value |",
        "|---|---|",
        f"| same hit/miss | {a['same_hit_fraction'] * 100:.3f} % of {a['rays']} rays |",
        f"| within 1 cm where both hit | {a['within_1cm_fraction'] * 100:.3f} % of {a['both_hit']} |",
        (f"| abs range diff median / p99 / p99.9 / max (m) | {a['abs_diff_median_m']:.2e} / "
         f"{a['abs_diff_p99_m']:.2e} / {a['abs_diff_p999_m']:.2e} / {a['abs_diff_max_m']:.2f} |"),
        f"| same semantic label where both hit | {a['same_label_fraction'] * 100:.3f} % |",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
