"""``unicve-sim skeletons ...``: the skeleton dataset commands."""

from __future__ import annotations

import argparse
from typing import Sequence


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="unicve-sim skeletons", description="Skeleton sequence datasets for "
                                "pedestrian action recognition (NTU RGB+D 25-joint layout).")
    p.add_argument("action", choices=["generate"], help="generate: stage pedestrians and write a dataset")
    p.add_argument("rest", nargs=argparse.REMAINDER)
    a, rest = p.parse_known_args(argv)
    from unicve_sim.datasets.skeletons import main as generate

    return int(generate([*a.rest, *rest]) or 0)
