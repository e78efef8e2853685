"""Post-hoc temperature scaling of the scene-mode logits, fitted on the validation split.

A mode's probability is read as "this mode is the scene's joint-best" (the reliability table counts it
so: ``metrics.joint_best_mode``). One temperature T divides the logits; it is the T that minimises the
cross-entropy of the joint-best mode on the validation windows (the training data's episodes whose
seed % val_every == val_every - 1, never the test episodes), with and without the plan input. Dividing
by T keeps the modes' order, so minADE/minFDE at K = 1 and 6 do not change; the mixture NLL does.
The checkpoint keeps T (``temperature``) and its fit (``calibration``); ``load_checkpoint`` applies it.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path

import torch

from agents.data.store import Dataset
from agents.world_model.data import WindowConfig, gather_windows, split_by_seed, window_starts
from agents.world_model.metrics import joint_best_mode

#: the search range of log T (T from 0.01 to 100)
LOG_T_RANGE = (-math.log(100.0), math.log(100.0))


def validation_logits(model: torch.nn.Module, ds: Dataset, rows: torch.Tensor, wcfg: WindowConfig,
                      batch_size: int = 256) -> tuple[torch.Tensor, torch.Tensor]:
    """Uncalibrated logits ``(n, M)`` and joint-best modes ``(n,)`` on ``rows``: every agent without the plan,
    the other agents with it (the two ways the model is used)."""
    logits, best = [], []
    saved = model.temperature.clone()
    model.temperature.fill_(1.0)
    try:
        with torch.no_grad():
            for i in range(0, len(rows), batch_size):
                b = gather_windows(ds.transitions, ds.map, rows[i:i + batch_size], wcfg)
                for use_plan in (False, True):
                    mask = b["fut_mask"].clone()
                    if use_plan:
                        mask[:, 0] = False
                    loc, _, lg = model(b, use_plan)
                    bm, ok = joint_best_mode(loc, b["fut"], mask)
                    logits.append(lg[ok].double())
                    best.append(bm[ok])
    finally:
        model.temperature.copy_(saved)
    return torch.cat(logits), torch.cat(best)


def cross_entropy(logits: torch.Tensor, best: torch.Tensor, temperature: float) -> float:
    """Mean negative log-probability of the joint-best mode at ``temperature``."""
    return float(-torch.log_softmax(logits / temperature, -1).gather(1, best[:, None]).mean())


def fit_temperature(logits: torch.Tensor, best: torch.Tensor, iters: int = 80) -> float:
    """The T minimising ``cross_entropy`` (golden-section search on log T; the loss is convex in 1 / T)."""
    if len(best) == 0:
        raise ValueError("no validation windows to fit the temperature on")
    lo, hi = LOG_T_RANGE
    g = (math.sqrt(5) - 1) / 2
    a, b = hi - g * (hi - lo), lo + g * (hi - lo)
    fa, fb = cross_entropy(logits, best, math.exp(a)), cross_entropy(logits, best, math.exp(b))
    for _ in range(iters):
        if fa < fb:
            hi, b, fb = b, a, fa
            a = hi - g * (hi - lo)
            fa = cross_entropy(logits, best, math.exp(a))
        else:
            lo, a, fa = a, b, fb
            b = lo + g * (hi - lo)
            fb = cross_entropy(logits, best, math.exp(b))
    return math.exp((lo + hi) / 2)


def calibrate(model: torch.nn.Module, ds: Dataset, wcfg: WindowConfig, val_every: int = 5, stride: int = 2) -> dict:
    """Fit T on the validation episodes of ``ds``; set it on ``model``; return T and the fit's numbers."""
    rows = window_starts(ds.transitions, stride)
    _, va = split_by_seed(ds.transitions, rows, val_every)
    if len(va) == 0:
        raise ValueError(f"no validation episodes (seed % {val_every} == {val_every - 1}) in "
                         f"{[m['task'] for m in ds.manifests]}: cannot fit the temperature")
    logits, best = validation_logits(model, ds, va, wcfg)
    t = fit_temperature(logits, best)
    model.temperature.fill_(t)
    return {"temperature": t, "val_windows": len(va), "pairs": len(best), "stride": stride,
            "val_cross_entropy_before": cross_entropy(logits, best, 1.0),
            "val_cross_entropy_after": cross_entropy(logits, best, t),
            "fitted_on": f"validation episodes (seed % {val_every} == {val_every - 1}), with and without the plan"}


def calibrate_checkpoints(checkpoints: Sequence[str | os.PathLike], ds: Dataset, stride: int = 2) -> list[dict]:
    """Fit and store the temperature of each checkpoint (rewritten atomically)."""
    from agents.world_model.train import load_checkpoint, save_checkpoint

    out = []
    for c in checkpoints:
        model, ck = load_checkpoint(c)
        fit = calibrate(model, ds, WindowConfig(**ck["window_config"]), int(ck["train_config"]["val_every"]), stride)
        ck["temperature"], ck["calibration"] = fit["temperature"], fit
        save_checkpoint(c, ck)
        out.append({"checkpoint": str(Path(c)), **fit})
    return out


__all__ = ["calibrate", "calibrate_checkpoints", "cross_entropy", "fit_temperature", "validation_logits"]
