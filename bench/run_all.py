"""`unicve-sim bench`: every benchmark section in one run, one JSON, one set of target lines.

Sections are the modules in this folder; each exposes ``main(argv)`` accepting ``--json PATH`` (and
``--quick`` for a seconds-long smoke run). Sections that fail are reported as failed, not skipped.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import sys
import tempfile
import time
import traceback
from pathlib import Path
from typing import Sequence

from bench.harness import machine_info, markdown_table, target

#: section name -> (module, argv for a full run, argv for a quick run)
SECTIONS: dict[str, tuple[str, list[str], list[str]]] = {
    "env": ("bench.bench_env", [], ["--steps", "20", "--repeats", "1", "--peer-seconds", "1"]),
    "cameras": ("bench.bench_cameras", [], ["--quick"]),
    "pedestrians": ("bench.bench_pedestrians", [], ["--seconds", "8", "--repeats", "1"]),
    "bev": ("bench.bench_bev", [], ["--quick"]),
    "lidar": ("bench.bench_lidar", ["--repeats", "30", "--no-pin"], ["--repeats", "2", "--buildings", "20", "--no-pin"]),
}


def _lidar_targets(res: dict) -> list[dict]:
    emb = res["backends"]["embree"]
    agree = res["agreement"]
    return [target("six-unit scan, 10 cars + 6 pedestrians (ms)", emb["ms_per_scan_median"], "<=", res["target_ms"]),
            target("hits within 1 cm of mj_multiRay (fraction)", agree["within_1cm_fraction"], ">=", 0.999)]


#: sections whose JSON predates the common ``targets`` list: derive it here.
DERIVED_TARGETS = {"lidar": _lidar_targets}


def main(argv: Sequence[str] | None = None) -> int:
    from unicve_sim.io import atomic_write_json

    p = argparse.ArgumentParser(prog="unicve-sim bench", description=__doc__)
    p.add_argument("--json", help="write the combined results here")
    p.add_argument("--only", nargs="*", choices=sorted(SECTIONS), help="run only these sections")
    p.add_argument("--quick", action="store_true", help="a seconds-long smoke run of each section")
    p.add_argument("--cpu", type=int, default=0, help="pin the run to this core (the targets are per core)")
    p.add_argument("--no-pin", action="store_true")
    a = p.parse_args(argv)
    if not a.no_pin and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {a.cpu})
    out = {"machine": machine_info(), "quick": a.quick, "pinned_cpu": None if a.no_pin else a.cpu, "sections": {}}
    targets = []
    for name in a.only or list(SECTIONS):
        module, full_args, quick_args = SECTIONS[name]
        print(f"\n## {name}\n", flush=True)
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / f"{name}.json"
            t0 = time.perf_counter()
            try:
                mod = importlib.import_module(module)
                rc = mod.main([*(quick_args if a.quick else full_args), "--json", str(path)])
                res = json.loads(path.read_text()) if path.exists() else {}
                ok = rc is None or isinstance(rc, dict) or rc == 0
                res["status"] = "ok" if ok and path.exists() else f"exit {rc!r}"
                if "targets" not in res and name in DERIVED_TARGETS:
                    res["targets"] = DERIVED_TARGETS[name](res)
            except Exception as e:  # a broken section is reported, the others still run
                traceback.print_exc()
                res = {"status": f"failed: {type(e).__name__}: {e}"}
            res["wall_s"] = time.perf_counter() - t0
        out["sections"][name] = res
        for t in res.get("targets", []):
            targets.append({"section": name, **t})
    out["targets"] = targets
    print("\n## targets\n")
    print(markdown_table(targets, ["section", "target", "measured", "bar", "met"]) if targets else "(none)")
    failed = [n for n, r in out["sections"].items() if r.get("status") != "ok"]
    if failed:
        print(f"\nsections that failed: {', '.join(failed)}")
    if a.json:
        atomic_write_json(a.json, out)
        print(f"wrote {a.json}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
