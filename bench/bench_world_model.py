"""World model inference: ``JTPWM.predict`` on a batch of 64 scenes (M = 6) on one CPU thread.

What the critic calls once per update (``agents.rl.objectives.WorldModelReturn``): the shipped checkpoint
(or ``--checkpoint``) on 64 windows spread over the first ``--steps`` steps of a freshly recorded
clean-expert ``bus_route`` episode (the left turn, the bus stop and the narrow road; 8 agent slots and 24
map tokens a scene, the plan input on). The model's per-agent layers run on the agents present only, so a
second row marks all 8 slots present: the worst case. Median of wall time and of the thread's CPU time
(which leaves out time the thread waited for a shared core); target: <= 5 ms on the route's scenes.
"""

from __future__ import annotations

import argparse
from typing import Any

from bench.harness import machine_info, markdown_table, target

TARGET_MS = 5.0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", default=None, help="where to write the JSON results")
    ap.add_argument("--quick", action="store_true", help="few repetitions (smoke run)")
    ap.add_argument("--checkpoint", default=None, help="JTPWM checkpoint (default: assets/world_model/jtpwm.pt)")
    ap.add_argument("--repeats", type=int, default=300)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--task", default="bus_route", help="task whose expert episode gives the scenes")
    ap.add_argument("--steps", type=int, default=1500, help="steps of that episode to record (from its start)")
    a = ap.parse_args(argv)

    from pathlib import Path

    import torch

    import assets
    from agents.world_model.data import WindowConfig
    from agents.world_model.evaluate import inference_time, record_episodes
    from agents.world_model.train import load_checkpoint

    torch.set_num_threads(1)
    path = Path(a.checkpoint) if a.checkpoint else Path(assets.__file__).resolve().parent / "world_model" / "jtpwm.pt"
    model, ck = load_checkpoint(path)
    ds = record_episodes(a.task, 10000, 1, max_steps=a.steps, progress=False)
    wcfg = WindowConfig(**ck["window_config"])
    reps = 20 if a.quick else a.repeats
    rows = []
    for label, dense in ((f"{a.task} scenes", False), ("every slot present", True)):
        r = inference_time(model, ds, wcfg, batch=a.batch, repeats=reps, all_present=dense)
        rows.append({"scenes": label, **r})
    print(markdown_table(rows, ["scenes", "batch", "modes", "agents", "present_agents", "map_tokens", "parameters",
                                "median_thread_ms", "median_ms", "p90_ms"]))
    res: dict[str, Any] = {"rows": rows, "task": a.task, "steps": a.steps, "checkpoint": str(path),
                           "model_config": ck["model_config"], "temperature": float(model.temperature)}
    res["targets"] = [target(f"JTPWM predict, {a.batch} {a.task} scenes, M = {rows[0]['modes']}, one thread "
                             "(thread ms)", rows[0]["median_thread_ms"], "<=", TARGET_MS, " ms")]
    res["machine"] = machine_info()
    if a.json:
        from unicve_sim.io import atomic_write_json

        atomic_write_json(a.json, res)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
