"""Training harness shared by HGNN-MSTF, its ablations and the baselines.

As in the paper where it fits two CPU cores: SGD with momentum 0.9, weight decay 4e-4, learning rate
0.05 (one epoch of linear warm-up, then cosine decay to 0 over the remaining steps), 40-frame windows,
softmax cross-entropy (eq. 15). Batch 32 and width 16 (32 in the last layer) are the CPU sizes.

Runs are seeded and resumable: the shuffling order of epoch e comes from ``(seed, e)`` and torch's
generator is reseeded from ``(seed, e)`` at every epoch start, so a run interrupted after any epoch and
resumed from its checkpoint ends bit-identical to an uninterrupted one (same thread count). The
checkpoint (model, optimiser, schedule, history) and the CSV log are rewritten atomically after every
epoch.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from agents.recognition.data import InputConfig, TensorSet
from agents.recognition.models import ModelConfig, build_model, parameter_count
from unicve_sim.io import atomic_path, atomic_write_text
from unicve_sim.validation import check_fields

CHECKPOINT = "checkpoint.pt"
FINAL = "model.pt"
LOG = "log.csv"
LOG_FIELDS = ("epoch", "lr", "train_loss", "train_acc", "val_acc", "test_acc", "seconds")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings (paper: SGD, momentum 0.9, weight decay 4e-4, lr 0.05)."""

    epochs: int = 12
    batch_size: int = 32
    lr: float = 0.05
    momentum: float = 0.9
    weight_decay: float = 4e-4
    warmup_epochs: int = 1
    seed: int = 0
    threads: int = 1
    eval_every: int = 0  # evaluate the test set every k epochs (0: only after the last one)
    group_by_views: bool = False  # batches of sequences seen in the same views (see ``epoch_batches``)
    patience: int = 0  # with a validation set: stop after this many epochs without a better one (0: never)

    def __post_init__(self) -> None:
        check_fields(self)
        for f in ("epochs", "batch_size", "threads"):
            v = getattr(self, f)
            if not (isinstance(v, int) and v > 0):
                raise ValueError(f"TrainConfig.{f} must be a positive int, got {v!r}")
        for f in ("warmup_epochs", "seed", "eval_every", "patience"):
            v = getattr(self, f)
            if not (isinstance(v, int) and v >= 0):
                raise ValueError(f"TrainConfig.{f} must be a non-negative int, got {v!r}")
        for f in ("lr", "momentum", "weight_decay"):
            v = getattr(self, f)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"TrainConfig.{f} must be a non-negative number, got {v!r}")
        if self.lr == 0:
            raise ValueError("TrainConfig.lr must be positive, got 0")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass
class TrainResult:
    model: nn.Module
    history: list[dict[str, float]]
    test_accuracy: float | None
    out_dir: Path | None
    best_epoch: int | None = None  # with a validation set: the epoch whose weights ``model`` holds
    best_val_accuracy: float | None = None


def lr_factor(step: int, steps_per_epoch: int, cfg: TrainConfig) -> float:
    """Linear warm-up over ``warmup_epochs``, then cosine decay to 0 at the end of training."""
    warm = cfg.warmup_epochs * steps_per_epoch
    total = cfg.epochs * steps_per_epoch
    if step < warm:
        return (step + 1) / warm
    span = max(1, total - warm)
    return 0.5 * (1.0 + math.cos(math.pi * min(1.0, (step - warm) / span)))


def epoch_batches(order: np.ndarray, batch_size: int, groups: np.ndarray | None = None,
                  rng: np.random.Generator | None = None) -> list[np.ndarray]:
    """Rows of each batch of an epoch, from the epoch's shuffled ``order``.

    Without ``groups``: consecutive slices of ``order``. With ``groups`` (a code per row, e.g. the set of
    views a sequence is seen in): each group's rows in shuffled order cut into batches, the batches of all
    groups then shuffled by ``rng``. A recogniser that skips the views nobody in its batch was seen in
    (HGNN) then does the work of the views seen only; the number of batches depends on the group sizes,
    not on the shuffle, so the schedule's length is fixed.
    """
    order = np.asarray(order)
    if groups is None:
        return [order[s: s + batch_size] for s in range(0, len(order), batch_size)]
    if rng is None:
        raise ValueError("grouped batches need the epoch's generator to shuffle them")
    g = np.asarray(groups)[order]
    batches = []
    for code in np.unique(g):
        rows = order[g == code]
        batches += [rows[s: s + batch_size] for s in range(0, len(rows), batch_size)]
    return [batches[i] for i in rng.permutation(len(batches))]


def _epoch_seed(seed: int, epoch: int) -> int:
    return int(np.random.SeedSequence([seed, epoch]).generate_state(1)[0])


@torch.no_grad()
def predict(model: nn.Module, data: TensorSet, batch_size: int = 128) -> tuple[np.ndarray, np.ndarray]:
    """Class probabilities (N, K) and labels (N,) of a set, in eval mode."""
    was = model.training
    model.eval()
    probs = []
    for x, m, _ in data.batches(batch_size):
        probs.append(F.softmax(model(x, m), dim=1))
    model.train(was)
    return torch.cat(probs).numpy(), data.y.numpy()


def accuracy(model: nn.Module, data: TensorSet) -> float:
    p, y = predict(model, data)
    return float((p.argmax(1) == y).mean())


def _save(path: Path, obj: dict[str, Any]) -> None:
    buf = io.BytesIO()
    torch.save(obj, buf)
    with atomic_path(path) as tmp:
        tmp.write_bytes(buf.getvalue())


def _write_log(path: Path, history: list[dict[str, float]]) -> None:
    out = io.StringIO()
    w = csv.DictWriter(out, fieldnames=LOG_FIELDS)
    w.writeheader()
    for row in history:
        w.writerow({k: row.get(k, "") for k in LOG_FIELDS})
    atomic_write_text(path, out.getvalue())


def model_bundle(model: nn.Module, model_cfg: ModelConfig, input_cfg: InputConfig, classes: list[str],
                 extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """Everything needed to rebuild a trained recogniser (weights, architecture, inputs, class names)."""
    return {"format": "unicve-recognition/1", "model_config": model_cfg.to_dict(), "input_config": input_cfg.to_dict(),
            "classes": list(classes), "state_dict": model.state_dict(), "parameters": parameter_count(model),
            **(extra or {})}


def _load(path: Path, what: str) -> Any:
    from unicve_sim.io import read_torch

    return read_torch(path, what)


def load_bundle(path: str | Path) -> tuple[nn.Module, InputConfig, dict[str, Any]]:
    """Rebuild a recogniser saved by ``model_bundle``; returns (model in eval mode, input config, bundle)."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"no recogniser checkpoint at {str(p)!r}")
    bundle = _load(p, "recogniser checkpoint")
    if not isinstance(bundle, dict) or bundle.get("format") != "unicve-recognition/1":
        raise ValueError(f"{str(p)!r} is not a recogniser checkpoint (format {bundle.get('format')!r})"
                         if isinstance(bundle, dict) else f"{str(p)!r} is not a recogniser checkpoint")
    model = build_model(ModelConfig.from_dict(bundle["model_config"]))
    model.load_state_dict(bundle["state_dict"])
    model.eval()
    return model, InputConfig.from_dict(bundle["input_config"]), bundle


def train(train_set: TensorSet, test_set: TensorSet | None, model_cfg: ModelConfig, cfg: TrainConfig,
          out_dir: str | Path | None = None, input_cfg: InputConfig | None = None,
          classes: list[str] | None = None, resume: bool = True, progress: bool = True,
          stop_after_epochs: int | None = None, meta: dict[str, Any] | None = None,
          on_epoch: Callable[[dict[str, float]], None] | None = None, val_set: TensorSet | None = None
          ) -> TrainResult:
    """Train ``model_cfg`` on ``train_set``; checkpoint into ``out_dir`` after every epoch.

    With ``val_set`` its accuracy is measured after every epoch, the weights of the best epoch are kept
    (they are what the returned model and ``model.pt`` hold: early stopping by model selection on the
    validation set) and, with ``cfg.patience``, training ends once that many epochs bring no better one.

    With ``resume`` and a checkpoint in ``out_dir`` whose configs match, training continues from it.
    ``stop_after_epochs`` ends this call after that many epochs of the run in total (an interruption, for
    tests); the final bundle ``model.pt`` is written only when all epochs are done.
    """
    from tqdm import tqdm

    input_cfg = input_cfg or InputConfig()
    torch.set_num_threads(cfg.threads)
    if len(train_set) == 0:
        raise ValueError("the training set is empty")
    if model_cfg.in_channels != train_set.x.shape[1] or model_cfg.num_views != train_set.x.shape[2] \
            or model_cfg.num_frames != train_set.x.shape[3]:
        raise ValueError(f"model expects (C, P, T) = ({model_cfg.in_channels}, {model_cfg.num_views}, "
                         f"{model_cfg.num_frames}), data is {tuple(train_set.x.shape[1:4])}")
    out = Path(out_dir) if out_dir is not None else None
    torch.manual_seed(cfg.seed)
    model = build_model(model_cfg)
    opt = torch.optim.SGD(model.parameters(), lr=cfg.lr, momentum=cfg.momentum, weight_decay=cfg.weight_decay,
                          nesterov=False)
    groups = train_set.view_patterns() if cfg.group_by_views else None
    steps_per_epoch = len(epoch_batches(np.arange(len(train_set)), cfg.batch_size, groups,
                                        np.random.default_rng(0)))
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: lr_factor(s, steps_per_epoch, cfg))
    history: list[dict[str, float]] = []
    start_epoch = 0
    best: dict[str, Any] = {"epoch": None, "val_acc": -1.0, "state": None}
    ident = {"model_config": model_cfg.to_dict(), "train_config": cfg.to_dict(), "input_config": input_cfg.to_dict(),
             "train_rows": len(train_set)}
    if out is not None and resume and (out / CHECKPOINT).is_file():
        ck = _load(out / CHECKPOINT, "training checkpoint")
        if ck.get("ident") != ident:
            raise ValueError(f"checkpoint in {str(out)!r} was made with other settings; "
                             f"use another --out or resume=False")
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        sched.load_state_dict(ck["scheduler"])
        history = list(ck["history"])
        start_epoch = int(ck["epoch"])
        best = ck.get("best", best)
    end_epoch = cfg.epochs if stop_after_epochs is None else min(cfg.epochs, int(stop_after_epochs))
    model.train()
    stopped = best["epoch"] is not None and cfg.patience and start_epoch - best["epoch"] >= cfg.patience
    for epoch in range(start_epoch, end_epoch if not stopped else start_epoch):
        t0 = time.perf_counter()
        seed = _epoch_seed(cfg.seed, epoch)
        torch.manual_seed(seed)
        rng = np.random.default_rng(seed)
        batches = epoch_batches(rng.permutation(len(train_set)), cfg.batch_size, groups, rng)
        tot_loss, tot_correct, seen = 0.0, 0, 0
        bar = tqdm(batches, total=steps_per_epoch, disable=not progress,
                   desc=f"{model_cfg.name} e{epoch + 1}/{cfg.epochs}", leave=False, unit="batch")
        for rows in bar:
            x, m, y = train_set.take(rows)
            logits = model(x, m)
            loss = F.cross_entropy(logits, y)
            if not torch.isfinite(loss):
                raise FloatingPointError(f"loss became {loss.item()} at epoch {epoch + 1}")
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            n = len(y)
            tot_loss += float(loss.detach()) * n
            tot_correct += int((logits.argmax(1) == y).sum())
            seen += n
            bar.set_postfix(loss=f"{tot_loss / seen:.3f}", acc=f"{tot_correct / seen:.3f}")
        row = {"epoch": epoch + 1, "lr": opt.param_groups[0]["lr"], "train_loss": tot_loss / seen,
               "train_acc": tot_correct / seen}
        last = epoch + 1 == cfg.epochs
        if test_set is not None and len(test_set) and (last or (cfg.eval_every and (epoch + 1) % cfg.eval_every == 0)):
            row["test_acc"] = accuracy(model, test_set)
        if val_set is not None and len(val_set):
            row["val_acc"] = accuracy(model, val_set)
            if row["val_acc"] > best["val_acc"]:
                best = {"epoch": epoch + 1, "val_acc": row["val_acc"],
                        "state": {k: v.detach().clone() for k, v in model.state_dict().items()}}
        row["seconds"] = time.perf_counter() - t0
        history.append(row)
        if on_epoch is not None:
            on_epoch(row)
        if out is not None:
            _save(out / CHECKPOINT, {"ident": ident, "epoch": epoch + 1, "model": model.state_dict(),
                                     "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
                                     "history": history, "best": best})
            _write_log(out / LOG, history)
        if best["epoch"] is not None and cfg.patience and epoch + 1 - best["epoch"] >= cfg.patience:
            break  # early stop
    stopped = best["epoch"] is not None and bool(cfg.patience) and bool(history) \
        and history[-1]["epoch"] - best["epoch"] >= cfg.patience
    done = bool(history) and (history[-1]["epoch"] == cfg.epochs or stopped)
    test_acc = history[-1].get("test_acc") if done else None
    if best["state"] is not None and done:
        model.load_state_dict(best["state"])
        if test_set is not None and len(test_set):
            test_acc = accuracy(model, test_set)  # of the weights kept
    if out is not None and done:
        _save(out / FINAL, model_bundle(model, model_cfg, input_cfg, classes or [], {
            "train_config": cfg.to_dict(), "history": history, "test_accuracy": test_acc,
            "best_epoch": best["epoch"], "best_val_accuracy": best["val_acc"] if best["epoch"] else None,
            **(meta or {})}))
    model.eval()
    return TrainResult(model=model, history=history, test_accuracy=test_acc, out_dir=out,
                       best_epoch=best["epoch"], best_val_accuracy=best["val_acc"] if best["epoch"] else None)
