"""``unicve-sim skeletons ...``: the skeleton dataset commands."""

from __future__ import annotations

import argparse
from typing import Sequence


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="unicve-sim skeletons", description="Skeleton sequence datasets for "
                                "pedestrian action recognition (NTU RGB+D 25-joint layout).")
    p.add_argument("action", choices=["generate"],
                   help="generate: stage pedestrians and write a dataset (`skeletons generate --help` for its options)")
    p.add_argument("rest", nargs=argparse.REMAINDER, help="the action's own options")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    a, rest = build_parser().parse_known_args(argv)
    from unicve_sim.datasets.skeletons import main as generate

    return int(generate([*a.rest, *rest]) or 0)
