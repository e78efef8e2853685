"""``unicve-sim data collect|info``: record driving datasets and inspect them."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

from agents.rl.intention import INTENTION_SOURCES


def _collect(a: argparse.Namespace) -> int:
    import torch

    from agents.data.collect import CollectConfig, collect
    from agents.data.scene import MapConfig

    torch.set_num_threads(1)
    cfg = CollectConfig(task=a.task, driver=a.driver, episodes=a.episodes, seed=a.seed, action_noise=a.action_noise,
                        noise_hold=a.noise_hold, max_steps=a.max_steps, sensors=tuple(a.sensors or ()),
                        map=MapConfig(nearest=a.map_tokens), reward=not a.no_reward, executor=a.executor,
                        expert_prob=a.expert_prob, intention=a.intention, stall_s=a.stall_s)
    _, _, manifest = collect(cfg, a.out, progress=not a.no_progress, overwrite=a.overwrite)
    print(json.dumps({"out": str(a.out), "task": a.task, "driver": a.driver, "executor": a.executor,
                      "expert_prob": a.expert_prob, "episodes": a.episodes,
                      "transitions": manifest["transitions"], "action_noise": a.action_noise,
                      "transitions_per_s": round(manifest["stats"]["transitions_per_s"], 1),
                      "wall_s": round(manifest["stats"]["wall_s"], 1),
                      "statuses": [e["status"] for e in manifest["per_episode"]]}, indent=2))
    return 0


def _info(a: argparse.Namespace) -> int:
    from agents.data.store import load_dataset

    ds = load_dataset(a.data)
    size = sum(f["bytes"] for m in ds.manifests for f in m["files"].values())
    print(json.dumps({"directories": [str(d) for d in a.data], "transitions": int(ds.transitions.batch_size[0]),
                      "map_tokens": int(ds.map.batch_size[0]), "bytes": size,
                      "tasks": sorted({m["task"] for m in ds.manifests}),
                      "keys": sorted("/".join(k) if isinstance(k, tuple) else k
                                     for k in ds.transitions.keys(include_nested=True, leaves_only=True))}, indent=2))
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="unicve-sim data", description="recorded driving datasets")
    sub = p.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("collect", help="drive a task and record transitions, scene tracks and map tokens")
    c.add_argument("--task", required=True)
    c.add_argument("--driver", default="expert", help="expert | no_interaction | pure_pursuit | full_throttle")
    c.add_argument("--episodes", type=int, default=1)
    c.add_argument("--executor", default=None,
                   help="driver whose action is executed (e.g. policy:runs/bc/policy.pt) while --driver labels "
                        "every step's expert_action (DAgger)")
    c.add_argument("--expert-prob", type=float, default=0.0,
                   help="with --executor: probability that a --noise-hold chunk executes --driver's action (beta)")
    c.add_argument("--seed", type=int, default=0, help="episode k uses seed + k")
    c.add_argument("--out", required=True, help="dataset directory (written atomically)")
    c.add_argument("--action-noise", type=float, default=0.0, help="sigma of the Gaussian added to each action component")
    c.add_argument("--noise-hold", type=int, default=1, help="hold each noise draw for this many steps")
    c.add_argument("--max-steps", type=int, default=None, help="truncate each episode after this many steps")
    c.add_argument("--sensors", nargs="*", help="extra observables to record (e.g. bev)")
    c.add_argument("--map-tokens", type=int, default=64, help="nearest map tokens kept per step (K)")
    c.add_argument("--no-reward", action="store_true", help="do not record the unified reward's terms")
    c.add_argument("--intention", choices=INTENTION_SOURCES, default=None,
                   help="record the pedestrian_intent observation (for policies trained with intentions)")
    c.add_argument("--stall-s", type=float, default=None,
                   help="end an episode after the bus has stood this many seconds with no red light ahead")
    c.add_argument("--overwrite", action="store_true")
    c.add_argument("--no-progress", action="store_true")
    c.set_defaults(func=_collect)
    i = sub.add_parser("info", help="verify and summarise one or several dataset directories")
    i.add_argument("data", nargs="+")
    i.set_defaults(func=_info)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
