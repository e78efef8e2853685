"""Retrain one DAgger iteration's aggregate with other network settings: an ablation on the same data.

DAgger's data depend on every earlier policy, so a network change in a full rerun changes the data as
well. This retrains BC on exactly the datasets iteration ``--iteration`` of every training seed of a
finished run trained on (same seed, steps and validation seeds as that retrain), with the network
options given, and drives each policy on the run's validation seeds::

    python -m agents.scripts.dagger_retrain --run out/dagger_req --iteration 4 --intent-summary \\
        --out out/dagger_req_gate

Writes OUT/seed<k>/bc/ (the BC run), OUT/seed<k>/validation.json and OUT/results.json (each seed's
validation beside the iteration's own). Test seeds are not driven.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

from agents.scripts.dagger import CONFIG_FILE, METRICS, DaggerConfig
from agents.scripts.learning_experiments import _mean_std, evaluate_policy, run_one


def retrain(run: Path, iteration: int, out: Path, intent_summary: bool, last_action: bool = True) -> dict[str, Any]:
    from unicve_sim.io import atomic_write_json

    path = run / CONFIG_FILE
    if not path.exists():
        raise ValueError(f"{run} holds no DAgger run ({path} is missing)")
    saved = DaggerConfig.from_dict(json.loads(path.read_text()))
    if not 0 <= iteration <= saved.iterations:
        raise ValueError(f"--iteration must be in [0, {saved.iterations}] for {run}, got {iteration}")
    cfg = replace(saved, intent_summary=intent_summary, last_action_obs=last_action)
    rows = []
    for seed in range(cfg.seeds):
        done = run / f"seed{seed}" / f"iter{iteration}" / "iteration.json"
        if not done.exists():
            raise ValueError(f"training seed {seed} has not finished iteration {iteration} ({done} is missing)")
        base = json.loads(done.read_text())
        d = out / f"seed{seed}"
        res = run_one(cfg.bc_config(tuple(base["bc_data"]), seed), d / "bc")
        val = evaluate_policy(f"policy:{d / 'bc' / 'policy.pt'}", cfg.task, cfg.validation_seeds(),
                              d / "validation.json")
        rows.append({"seed": seed, "trained_frames": int(res["frames"]), "bc_data": base["bc_data"],
                     "validation": {k: _mean_std(val, k)[0] for k in METRICS}, "validation_rows": val,
                     "iteration_validation": base["validation"]})
    result = {"run": str(run), "iteration": iteration, "network": cfg.bc_config(("-",), 0).network.to_dict(),
              "validation_seeds": cfg.validation_seeds(), "seeds": rows}
    atomic_write_json(out / "results.json", result)
    return result


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(prog="python -m agents.scripts.dagger_retrain", description=__doc__.split("\n\n")[0])
    p.add_argument("--run", type=Path, required=True, help="a finished DAgger run's --out")
    p.add_argument("--iteration", type=int, required=True, help="whose aggregate to retrain on")
    p.add_argument("--out", type=Path, required=True, help="where the retrained policies go")
    p.add_argument("--intent-summary", action="store_true", help="NetworkConfig.intent_summary")
    p.add_argument("--no-last-action", dest="last_action", action="store_false",
                   help="NetworkConfig.last_action off: the policies without their last action")
    a = p.parse_args(argv)
    try:
        res = retrain(a.run, a.iteration, a.out, a.intent_summary, a.last_action)
    except ValueError as e:
        p.error(str(e))
    print(shlex.join(["python", "-m", "agents.scripts.dagger_retrain", *argv]))
    for r in res["seeds"]:
        v, b = r["validation"], r["iteration_validation"]
        print(f"seed {r['seed']}: validation RC {v['route_completion']:.1f} DS {v['driving_score']:.1f} "
              f"(iteration {a.iteration}: RC {b['route_completion']:.1f} DS {b['driving_score']:.1f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
