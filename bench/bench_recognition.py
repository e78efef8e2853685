"""HGNN-MSTF cost: CPU seconds per training epoch (one thread) and per sequence at inference (batch 1).

Times the current implementation against the one at a git revision (``--baseline-rev``, default the
last commit before the channel-first rewrite), on the same generated sequences, interleaved repeat by
repeat so load from other jobs falls on all alike. Each version runs its own default architecture
(``current``: graph layers from 5 Hz, ``input_stride`` 2); ``current_10hz`` is the current code with the
baseline's frame rates (``input_stride`` 1, strides 2, 2, 2), which separates the code from the
architecture. Random batches, as the results protocol trains. Clock: process CPU time (``time.process_time``),
one torch thread; waiting for a core shared with other jobs is not counted, contention for memory
bandwidth is. The baseline's modules are read with ``git show`` into a temporary package: nothing in
the work tree changes.

    .venv/bin/python -m bench.bench_recognition --json out/bench/recognition.json
"""

from __future__ import annotations

import argparse
import importlib
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.harness import machine_info

BASELINE_REV = "ed58aae"  # HGNN-MSTF with channel-last einsum convolutions
TARGET_EPOCH_SPEEDUP = 5.0
TARGET_INFERENCE_MS = 1.0
TEN_HZ = {"input_stride": 1, "strides": (2, 2, 2)}  # the baseline's frame rates, in the current code


def baseline_models(rev: str, root: Path, into: Path):
    """The ``agents.recognition.models`` module of revision ``rev``, importable as ``recognition_rev``."""
    pkg = into / "recognition_rev"
    pkg.mkdir(parents=True, exist_ok=True)
    for name in ("models", "hypergraph"):
        src = subprocess.run(["git", "show", f"{rev}:agents/recognition/{name}.py"], cwd=root, check=True,
                             capture_output=True, text=True).stdout
        src = src.replace("from agents.recognition import hypergraph", "from recognition_rev import hypergraph")
        src = src.replace("from agents.recognition.hypergraph import", "from recognition_rev.hypergraph import")
        (pkg / f"{name}.py").write_text(src)
    (pkg / "__init__.py").write_text("")
    sys.path.insert(0, str(into))
    return importlib.import_module("recognition_rev.models")


def _epoch_seconds(models, data, cfg_kwargs: dict, batch_size: int, seed: int) -> float:
    """CPU seconds of one training epoch (forward, backward, SGD step) over ``data``."""
    import torch
    from torch.nn import functional as F

    from agents.recognition.train import epoch_batches

    torch.manual_seed(seed)
    model = models.build_model(models.ModelConfig(**cfg_kwargs)).train()
    opt = torch.optim.SGD(model.parameters(), lr=0.05, momentum=0.9, weight_decay=4e-4)
    rng = np.random.default_rng(seed)
    batches = epoch_batches(rng.permutation(len(data)), batch_size)
    x, m, y = data.take(batches[0])  # warm-up step, not timed
    F.cross_entropy(model(x, m), y).backward()
    opt.zero_grad(set_to_none=True)
    t0 = time.process_time()
    for rows in batches:
        x, m, y = data.take(rows)
        loss = F.cross_entropy(model(x, m), y)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    return time.process_time() - t0


def _inference_ms(models, data, cfg_kwargs: dict, sequences: int, traced: bool) -> float:
    """Median CPU ms of one forward pass at batch 1 over ``sequences`` sequences (eval mode)."""
    import torch

    from agents.recognition.inference import TracedRecogniser

    torch.manual_seed(0)
    model = models.build_model(models.ModelConfig(**cfg_kwargs)).eval()
    fn = TracedRecogniser(model) if traced else model
    times = []
    with torch.inference_mode():
        for i in range(sequences):
            x, m = data.x[i: i + 1], data.mask[i: i + 1]
            for _ in range(2):  # warm-up (and the trace of this view set)
                fn(x, m)
            t0 = time.process_time()
            for _ in range(5):
                fn(x, m)
            times.append((time.process_time() - t0) / 5)
    return 1e3 * float(np.median(times))


def run(data_dir: str | None, baseline_rev: str, repeats: int, rows: int, sequences: int,
        batch_size: int = 32) -> dict[str, Any]:
    import torch

    from agents.recognition import models as current
    from agents.recognition.data import InputConfig, load_dataset, split_rows, tensor_set
    from agents.recognition.experiments import ensure_dataset

    torch.set_num_threads(1)
    root = Path(__file__).resolve().parents[1]
    data = Path(data_dir) if data_dir else ensure_dataset(root / "out/bench/recognition_data", 800, 0, 40)
    arrays, meta = load_dataset(data)
    train_rows, test_rows = split_rows(arrays, meta, "cross_subject")
    icfg = InputConfig()
    tr = tensor_set(arrays, train_rows[:rows], icfg)
    te = tensor_set(arrays, test_rows[:sequences], icfg)
    cfg = {"name": "hgnn_mstf", "in_channels": icfg.in_channels, "num_views": icfg.num_views,
           "num_frames": int(arrays["joints3d"].shape[1]), "num_classes": len(meta["classes"])}
    with tempfile.TemporaryDirectory() as tmp:
        base = baseline_models(baseline_rev, root, Path(tmp))
        variants = {"baseline": (base, cfg), "current_10hz": (current, {**cfg, **TEN_HZ}), "current": (current, cfg)}
        epoch = {k: [] for k in variants}
        for r in range(repeats):
            for name, (mod, kw) in variants.items():
                epoch[name].append(_epoch_seconds(mod, tr, kw, batch_size, seed=r))
                print(f"repeat {r}: {name} {epoch[name][-1]:.1f} s CPU / epoch", flush=True)
        infer = {}
        for name, (mod, kw) in variants.items():
            infer[name] = {"eager_ms": _inference_ms(mod, te, kw, sequences, traced=False),
                           "traced_ms": _inference_ms(mod, te, kw, sequences, traced=True)}
    med = {k: float(np.median(v)) for k, v in epoch.items()}
    return {
        "machine": machine_info(), "baseline_rev": baseline_rev, "data": str(data), "train_rows": len(tr),
        "batch_size": batch_size, "repeats": repeats, "inference_sequences": len(te),
        "epoch_cpu_seconds": epoch, "epoch_cpu_seconds_median": med,
        "epoch_speedup": {k: med["baseline"] / med[k] for k in med},
        "inference_cpu_ms_batch1": infer,
        "targets": {"epoch_speedup": TARGET_EPOCH_SPEEDUP, "inference_ms": TARGET_INFERENCE_MS},
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--data", default=None, metavar="DIR",
                   help="a generated skeleton dataset (default: generate 800 sequences, seed 0, under out/bench)")
    p.add_argument("--baseline-rev", default=BASELINE_REV, help="git revision to compare with (default: %(default)s)")
    p.add_argument("--repeats", type=int, default=2, help="timed epochs per variant (default: %(default)s)")
    p.add_argument("--rows", type=int, default=400, help="training rows per epoch (default: %(default)s)")
    p.add_argument("--sequences", type=int, default=20, help="test sequences timed at batch 1 (default: %(default)s)")
    p.add_argument("--json", default=None, metavar="PATH", help="write the result here (default: print only)")
    a = p.parse_args(argv)
    for f in ("repeats", "rows", "sequences"):
        if getattr(a, f) <= 0:
            raise ValueError(f"--{f} must be positive, got {getattr(a, f)!r}")
    res = run(a.data, a.baseline_rev, a.repeats, a.rows, a.sequences)
    text = json.dumps(res, indent=2)
    if a.json:
        from unicve_sim.io import atomic_write_text

        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(a.json, text + "\n")
    print(json.dumps({k: res[k] for k in ("epoch_cpu_seconds_median", "epoch_speedup", "inference_cpu_ms_batch1")},
                     indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
