"""Shared benchmark plumbing: machine description, timing with warm-up, tables, JSON.

Every benchmark reports medians and spread over timed repetitions after a warm-up, the CPU model,
core count, package versions and its configuration, so a number can be traced to how it was made.
"""

from __future__ import annotations

import importlib.metadata
import os
import platform
import statistics
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Sequence

PACKAGES = ("mujoco", "dm-control", "numpy", "torch", "torchrl", "trimesh", "embreex", "highway-env",
            "unicve-sim")


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_info() -> dict[str, Any]:
    versions = {}
    for pkg in PACKAGES:
        try:
            versions[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            versions[pkg] = None
    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:
        affinity = os.cpu_count()
    return {"cpu": cpu_model(), "cores": os.cpu_count(), "cores_usable": affinity,
            "python": platform.python_version(), "platform": platform.platform(), "versions": versions,
            "mujoco_gl": os.environ.get("MUJOCO_GL"), "time": time.strftime("%Y-%m-%dT%H:%M:%S%z")}


@dataclass(frozen=True)
class Timing:
    """Seconds per call: median, min, max and interquartile range over ``repeats`` timed blocks."""

    median: float
    minimum: float
    maximum: float
    iqr: float
    repeats: int
    calls_per_repeat: int

    def to_dict(self) -> dict[str, float]:
        return {"median_s": self.median, "min_s": self.minimum, "max_s": self.maximum, "iqr_s": self.iqr,
                "repeats": self.repeats, "calls_per_repeat": self.calls_per_repeat}


def time_calls(fn: Callable[[], Any], calls: int, repeats: int = 5, warmup: int = 1,
               setup: Callable[[], Any] | None = None) -> Timing:
    """Time ``calls`` consecutive calls of ``fn``, ``repeats`` times after ``warmup`` untimed blocks."""
    if calls < 1 or repeats < 1:
        raise ValueError(f"calls and repeats must be >= 1, got {calls}, {repeats}")
    per_call = []
    for k in range(warmup + repeats):
        if setup is not None:
            setup()
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        dt = (time.perf_counter() - t0) / calls
        if k >= warmup:
            per_call.append(dt)
    q = statistics.quantiles(per_call, n=4) if len(per_call) >= 2 else [per_call[0]] * 3
    return Timing(statistics.median(per_call), min(per_call), max(per_call), q[2] - q[0], repeats, calls)


def markdown_table(rows: Sequence[dict[str, Any]], cols: Sequence[str] | None = None) -> str:
    if not rows:
        return "(no rows)"
    cols = list(cols or rows[0].keys())
    cells = [[_cell(r.get(c, "")) for c in cols] for r in rows]
    w = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(cols)]
    lines = ["| " + " | ".join(c.ljust(w[i]) for i, c in enumerate(cols)) + " |",
             "|" + "|".join("-" * (x + 2) for x in w) + "|"]
    lines += ["| " + " | ".join(v.ljust(w[i]) for i, v in enumerate(row)) + " |" for row in cells]
    return "\n".join(lines)


def _cell(v: Any) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if v == 0 or 0.01 <= abs(v) < 1e5:
            return f"{v:.3g}" if abs(v) < 10 else f"{v:.1f}"
        return f"{v:.3e}"
    return str(v)


def target(name: str, value: float, op: str, threshold: float, unit: str = "") -> dict[str, Any]:
    """A target line: met or not, with the measured value beside the bar."""
    ops = {">=": value >= threshold, "<=": value <= threshold}
    if op not in ops:
        raise ValueError(f"unknown comparison {op!r}")
    return {"target": name, "measured": value, "bar": f"{op} {threshold}{unit}", "met": bool(ops[op])}


def single_thread_env() -> None:
    """One core for the timed code (the targets are per core)."""
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass


def concat_rows(*groups: Iterable[dict]) -> list[dict]:
    return [r for g in groups for r in g]
