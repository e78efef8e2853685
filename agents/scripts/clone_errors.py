"""How far a cloned policy's actions are from the expert's labels, on recorded datasets, without driving.

Driving tells whether a clone completes the route; this tells where its actions part from the teacher's:
on the expert's own states (the BC data) and on states clones drove into (DAgger's collected data,
labelled by the teacher at every step), sliced by what the bus was doing. The pedal is ``throttle -
brake`` (the expert presses one at a time)::

    python -m agents.scripts.clone_errors --policy mse=out/bc/policy.pt bins=out/bc_bins/policy.pt \\
        --data expert=out/dg/data/bus_route-completed100 visited=out/dg/run/seed0/iter1/data,... \\
        --json docs/learning/pedal_bins/clone_errors.json
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import torch

from agents.scripts.utils import starting_frames

#: slices of the frames: name -> mask from (speed, expert pedal)
SLICES = {
    "all": lambda v, u: torch.ones_like(u, dtype=torch.bool),
    "standing": lambda v, u: v.abs() < 0.1,
    "expert brakes hard": lambda v, u: u < -0.3,
    "expert pulls away": lambda v, u: (v.abs() < 0.1) & (u > 0),
    "expert starts (< 1 m/s)": starting_frames,  # what --bc-start-weight oversamples
}


def clone_errors(policy: str | Path, data: list[str]) -> list[dict[str, Any]]:
    """One row a slice: frames, mean absolute pedal and steer errors, the share of frames with both pedals
    pressed (more than 0.01 each) and the share where the clone's pedal has the expert's sign (both
    driving on, or both braking or coasting); None where a slice has no frames."""
    from agents.rl.modules import NetworkConfig
    from agents.scripts.utils import bc_dataset, load_policy

    actor, payload = load_policy(policy)
    batch = bc_dataset(tuple(data), NetworkConfig(**payload["network"]).in_keys())
    with torch.no_grad():
        act = actor(batch.exclude("expert_action").clone(False))["action"]
    expert = batch["expert_action"]
    u, u_hat = expert[:, 0] - expert[:, 1], act[:, 0] - act[:, 1]
    speed = batch["ego_state"][:, 0]
    both = (act[:, 0] > 0.01) & (act[:, 1] > 0.01)
    rows = []
    for name, select in SLICES.items():
        m = select(speed, u)
        n = int(m.sum())
        rows.append({"slice": name, "frames": n,
                     "pedal_mae": float((u - u_hat)[m].abs().mean()) if n else None,
                     "steer_mae": float((expert[:, 2] - act[:, 2])[m].abs().mean()) if n else None,
                     "both_pedals": float(both[m].float().mean()) if n else None,
                     "pedal_sign_agrees": float(((u_hat > 0) == (u > 0))[m].float().mean()) if n else None})
    return rows


def _named(values: list[str], what: str) -> dict[str, str]:
    out = {}
    for v in values:
        name, sep, rest = v.partition("=")
        if not sep or not name or not rest:
            raise ValueError(f"--{what} {v!r}: give NAME=PATH[,PATH...]")
        out[name] = rest
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m agents.scripts.clone_errors", description=__doc__.split("\n")[0])
    p.add_argument("--policy", nargs="+", required=True, help="NAME=policy.pt")
    p.add_argument("--data", nargs="+", required=True, help="NAME=dataset dir[,dir...] (unicve-sim data collect)")
    p.add_argument("--json", type=Path, default=None, help="write the rows here")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    try:
        policies, datas = _named(a.policy, "policy"), _named(a.data, "data")
        rows = []
        for dname, dirs in datas.items():
            for pname, path in policies.items():
                for r in clone_errors(path, dirs.split(",")):
                    rows.append({"data": dname, "policy": pname, **r})
                    f = {k: "-" if r[k] is None else f"{r[k]:.3f}" for k in
                         ("pedal_mae", "steer_mae", "both_pedals", "pedal_sign_agrees")}
                    print(f"{dname:10s} {pname:10s} {r['slice']:20s} {r['frames']:7d} frames  pedal MAE "
                          f"{f['pedal_mae']}  steer MAE {f['steer_mae']}  both pedals {f['both_pedals']}  "
                          f"pedal sign agrees {f['pedal_sign_agrees']}", flush=True)
    except ValueError as e:
        p.error(str(e))
    if a.json is not None:
        from unicve_sim.io import atomic_write_json

        atomic_write_json(a.json, {"command": " ".join(["python -m agents.scripts.clone_errors", *(argv or sys.argv[1:])]),
                                   "policies": policies, "data": datas, "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
