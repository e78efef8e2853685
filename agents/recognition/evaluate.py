"""Accuracy, confusion matrices, parameter counts and CPU inference time of recognisers."""

from __future__ import annotations

import io
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from agents.recognition.data import PROTOCOLS, TensorSet, load_dataset, split_rows, tensor_set
from agents.recognition.models import parameter_count
from agents.recognition.train import load_bundle, predict
from unicve_sim.io import atomic_path, atomic_write_json


def confusion_matrix(y_true: np.ndarray, y_pred: np.ndarray, num_classes: int) -> np.ndarray:
    """(K, K) counts; row = true class, column = predicted class."""
    y_true, y_pred = np.asarray(y_true, np.int64), np.asarray(y_pred, np.int64)
    if y_true.shape != y_pred.shape:
        raise ValueError(f"label shapes differ: {y_true.shape} vs {y_pred.shape}")
    for name, y in (("true", y_true), ("predicted", y_pred)):
        if y.size and (y.min() < 0 or y.max() >= num_classes):
            raise ValueError(f"{name} labels outside [0, {num_classes}): {np.unique(y)}")
    c = np.zeros((num_classes, num_classes), np.int64)
    np.add.at(c, (y_true, y_pred), 1)
    return c


def summarise(probs: np.ndarray, labels: np.ndarray, classes: list[str]) -> dict[str, Any]:
    """Accuracy, per-class recall and the confusion matrix of predictions."""
    pred = probs.argmax(axis=1)
    conf = confusion_matrix(labels, pred, len(classes))
    support = conf.sum(axis=1)
    per_class = np.where(support > 0, np.diag(conf) / np.maximum(support, 1), np.nan)
    return {"samples": len(labels), "accuracy": float((pred == labels).mean()) if len(labels) else float("nan"),
            "per_class_accuracy": {c: (None if np.isnan(a) else float(a)) for c, a in zip(classes, per_class)},
            "confusion": conf.tolist(), "classes": list(classes)}


def evaluate(model: nn.Module, data: TensorSet, classes: list[str]) -> dict[str, Any]:
    probs, labels = predict(model, data)
    return summarise(probs, labels, classes)


def plot_confusion(confusion: np.ndarray, classes: list[str], path: str | Path, title: str = "") -> Path:
    """Row-normalised confusion matrix as a PNG (atomic write)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = np.asarray(confusion, dtype=float)
    norm = c / np.maximum(c.sum(axis=1, keepdims=True), 1.0)
    fig, ax = plt.subplots(figsize=(6.4, 5.6), dpi=110)
    im = ax.imshow(norm, vmin=0.0, vmax=1.0, cmap="Blues")
    ax.set_xticks(range(len(classes)), classes, rotation=40, ha="right", fontsize=8)
    ax.set_yticks(range(len(classes)), classes, fontsize=8)
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    for i in range(len(classes)):
        for j in range(len(classes)):
            if c[i, j]:
                ax.text(j, i, f"{norm[i, j]:.2f}", ha="center", va="center", fontsize=7,
                        color="white" if norm[i, j] > 0.6 else "black")
    ax.set_title(title, fontsize=9)
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    with atomic_path(path) as tmp:
        tmp.write_bytes(buf.getvalue())
    return Path(path)


def median_time(fn, repeats: int, clock: str = "cpu") -> float:
    """Median seconds of ``fn()`` over ``repeats`` calls after 3 warm-up calls.

    ``clock="cpu"`` counts the calling thread's CPU time (``time.thread_time``): with one torch thread
    all the work runs on it, and time spent waiting for a core shared with other jobs is left out, so
    the number is the cost of the computation itself. ``clock="wall"`` is elapsed time.
    """
    if repeats <= 0:
        raise ValueError(f"repeats must be positive, got {repeats!r}")
    if clock not in ("cpu", "wall"):
        raise ValueError(f"clock must be 'cpu' or 'wall', got {clock!r}")
    now = time.thread_time if clock == "cpu" else time.perf_counter
    for _ in range(3):
        fn()
    times = []
    for _ in range(repeats):
        t0 = now()
        fn()
        times.append(now() - t0)
    return float(np.median(times))


@torch.inference_mode()
def inference_time(model: nn.Module, x: torch.Tensor, mask: torch.Tensor, repeats: int = 50,
                   threads: int = 1, clock: str = "cpu") -> float:
    """Median seconds per forward pass on CPU of one batch (batch 1: time per sequence), see ``median_time``."""
    old = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        model.eval()
        with torch.inference_mode():  # as at inference: no autograd graph, batch norms folded
            return median_time(lambda: model(x, mask), repeats, clock)
    finally:
        torch.set_num_threads(old)


def evaluate_checkpoint(checkpoint: str | Path, data_dir: str | Path, json_path: str | Path | None = None,
                        plot: str | Path | None = None) -> dict[str, Any]:
    """Evaluate a saved recogniser on every sequence of a generated dataset (and on each split's test
    rows), with parameter count and CPU time per sequence; optionally write JSON and a confusion plot."""
    model, input_cfg, bundle = load_bundle(checkpoint)
    arrays, meta = load_dataset(data_dir)
    classes = list(meta["classes"])
    if classes != list(bundle["classes"]):
        raise ValueError(f"dataset classes {classes} differ from the checkpoint's {bundle['classes']}")
    everything = tensor_set(arrays, np.arange(len(arrays["label"])), input_cfg)
    probs, labels = predict(model, everything)
    out = summarise(probs, labels, classes)
    out["splits"] = {}
    for protocol in PROTOCOLS:
        _, test = split_rows(arrays, meta, protocol)
        if len(test):
            out["splits"][protocol] = summarise(probs[test], labels[test], classes)
    out.update({"checkpoint": str(checkpoint), "data": str(data_dir), "model": bundle["model_config"]["name"],
                "parameters": parameter_count(model),
                "cpu_seconds_per_sequence": inference_time(model, everything.x[:1], everything.mask[:1]),
                "dataset_seed": meta.get("config", {}).get("seed")})
    if plot is not None:
        plot_confusion(np.array(out["confusion"]), classes, plot,
                       f"{out['model']} on {Path(data_dir).name}: accuracy {out['accuracy']:.3f}")
        out["plot"] = str(plot)
    if json_path is not None:
        atomic_write_json(json_path, out)
    return out
