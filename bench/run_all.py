"""`unicve-sim bench`: every benchmark section in one run, one JSON, one set of target lines.

Sections are the modules in this folder; each exposes ``main(argv)`` accepting ``--json PATH`` (and
``--quick`` for a seconds-long smoke run). Sections that fail are reported as failed, not skipped.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import tempfile
import time
import traceback
from pathlib import Path
from typing import Sequence

from bench.harness import machine_info, markdown_table

#: section name -> (module, argv for a full run, argv for a quick run)
SECTIONS: dict[str, tuple[str, list[str], list[str]]] = {
    "env": ("bench.bench_env", [], ["--steps", "20", "--repeats", "1", "--peer-seconds", "1"]),
}


def main(argv: Sequence[str] | None = None) -> int:
    from unicve_sim.io import atomic_write_json

    p = argparse.ArgumentParser(prog="unicve-sim bench", description=__doc__)
    p.add_argument("--json", help="write the combined results here")
    p.add_argument("--only", nargs="*", choices=sorted(SECTIONS), help="run only these sections")
    p.add_argument("--quick", action="store_true", help="a seconds-long smoke run of each section")
    a = p.parse_args(argv)
    out = {"machine": machine_info(), "quick": a.quick, "sections": {}}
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
                res["status"] = "ok" if not rc else f"exit {rc}"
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
