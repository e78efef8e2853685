"""Training JTPWM on recorded datasets: seed-split validation, best-by-validation checkpoint.

The checkpoint is a plain dict of tensors and numbers (``torch.load(path, weights_only=True)``): the
state dict, the model/window/train configs, the baselines' fitted Laplace scales, the training history
and the validation metrics of the kept weights. It is written atomically at every improvement, so an
interrupted run leaves its best checkpoint so far.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from agents.data.store import Dataset, load_dataset
from agents.world_model.baselines import BASELINES, fit_scales
from agents.world_model.data import WindowConfig, gather_windows, split_by_seed, window_starts
from agents.world_model.model import JTPWM, ModelConfig, loss_fn, parameter_count
from unicve_sim.validation import check_fields

CHECKPOINT_FORMAT = "jtpwm-1"


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation and bookkeeping of one training run."""

    steps: int = 3000
    batch_size: int = 64
    lr: float = 2e-3
    weight_decay: float = 1e-4
    seed: int = 0
    threads: int = 1
    val_every: int = 5  # an episode is validation when its seed % val_every == val_every - 1
    eval_interval: int = 250
    val_windows: int = 1024
    stride: int = 1
    grad_clip: float = 1.0
    calibrate: bool = True  # fit the logits' temperature on the validation split after training
    windows: WindowConfig = field(default_factory=WindowConfig)

    def __post_init__(self) -> None:
        check_fields(self)
        for name in ("steps", "batch_size", "threads", "val_every", "eval_interval", "val_windows", "stride"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if not (self.lr > 0 and math.isfinite(self.lr)):
            raise ValueError(f"lr must be > 0, got {self.lr!r}")


def window_groups(ds: Dataset, rows: torch.Tensor) -> np.ndarray:
    """The task name of each window (for per-scenario rows)."""
    names = np.array([m["task"] for m in ds.manifests])
    return names[ds.transitions["dataset"][rows].numpy()] if "dataset" in ds.transitions.keys() else \
        np.full(len(rows), ds.manifests[0]["task"])


def _batches(ds: Dataset, rows: torch.Tensor, cfg: WindowConfig, size: int = 256):
    for i in range(0, len(rows), size):
        yield gather_windows(ds.transitions, ds.map, rows[i:i + size], cfg)


def validation_loss(model: JTPWM, ds: Dataset, rows: torch.Tensor, cfg: WindowConfig) -> dict[str, float]:
    """Per-point NLL on ``rows`` without and with the plan input."""
    model.eval()
    out = {}
    with torch.no_grad():
        for use_plan in (False, True):
            tot, n = 0.0, 0
            for b in _batches(ds, rows, cfg):
                flag = torch.full((len(b["valid"]),), use_plan)
                tot += float(loss_fn(model, b, flag)) * len(flag)
                n += len(flag)
            out["val_nll_plan" if use_plan else "val_nll"] = tot / max(n, 1)
    model.train()
    return out


def save_checkpoint(path: str | os.PathLike, payload: dict) -> Path:
    from unicve_sim.io import atomic_path

    with atomic_path(path, suffix=".pt") as tmp:
        torch.save(payload, tmp)
    return Path(path)


def load_checkpoint(path: str | os.PathLike) -> tuple[JTPWM, dict]:
    """The model (eval mode) and the checkpoint dict; loaded with ``weights_only=True``."""
    from unicve_sim.io import read_torch

    p = Path(path)
    ck = read_torch(p, "world-model checkpoint")
    if not isinstance(ck, dict) or ck.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"checkpoint {p} is not a {CHECKPOINT_FORMAT} checkpoint")
    model = JTPWM(ModelConfig(**ck["model_config"]))
    model.load_state_dict(ck["state_dict"])
    t = float(ck.get("temperature", 1.0))  # fitted on the validation split (agents.world_model.calibrate)
    if not (math.isfinite(t) and t > 0):
        raise ValueError(f"checkpoint {p} has a bad temperature {t!r} (must be finite and > 0)")
    model.temperature.fill_(t)
    model.eval()
    return model, ck


def train(data: Sequence[str | os.PathLike] | Dataset, out: str | os.PathLike, model_config: ModelConfig = ModelConfig(),
          config: TrainConfig = TrainConfig(), progress: bool = True) -> dict:
    """Train, keep the best validation checkpoint at ``out``; return its metrics and history."""
    from tqdm import tqdm

    from unicve_sim.io import read_torch

    torch.set_num_threads(config.threads)
    ds = data if isinstance(data, Dataset) else load_dataset(list(data))
    wcfg = config.windows
    rows = window_starts(ds.transitions, config.stride)
    tr_rows, va_rows = split_by_seed(ds.transitions, rows, config.val_every)
    if len(tr_rows) == 0:
        raise ValueError(f"no training windows in {[m['task'] for m in ds.manifests]} (episodes shorter than 4 s?)")
    gen = torch.Generator().manual_seed(config.seed)
    if len(va_rows) > config.val_windows:
        va_rows = va_rows[torch.randperm(len(va_rows), generator=gen)[:config.val_windows]]
    fit_rows = tr_rows[torch.randperm(len(tr_rows), generator=gen)[:4096]]
    scales = {name: fit_scales(_batches(ds, fit_rows, wcfg), name) for name in BASELINES}
    with torch.random.fork_rng():
        torch.manual_seed(config.seed)  # the initial weights come from the run's seed
        model = JTPWM(model_config)
    opt = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=config.lr, total_steps=config.steps, pct_start=0.05)
    history, best = [], {"val_nll": float("inf")}
    meta = {"data": [{"task": m["task"], "driver": m["driver"], "action_noise": m["action_noise"],
                      "episode_seeds": m["episode_seeds"], "transitions": m["transitions"],
                      "code_version": m["code_version"]} for m in ds.manifests],
            "train_windows": int(len(tr_rows)), "val_windows": int(len(va_rows))}
    t0 = time.perf_counter()
    running = []
    bar = tqdm(range(1, config.steps + 1), desc=f"train seed {config.seed}", disable=not progress, mininterval=2.0)
    model.train()
    for step in bar:
        idx = tr_rows[torch.randint(len(tr_rows), (config.batch_size,), generator=gen)]
        batch = gather_windows(ds.transitions, ds.map, idx, wcfg)
        use_plan = torch.rand(config.batch_size, generator=gen) >= model_config.plan_drop
        loss = loss_fn(model, batch, use_plan)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
        opt.step()
        sched.step()
        running.append(float(loss.detach()))
        if step % config.eval_interval == 0 or step == config.steps:
            rec = {"step": step, "train_nll": float(np.mean(running)), "wall_s": time.perf_counter() - t0}
            running = []
            if len(va_rows):
                rec.update(validation_loss(model, ds, va_rows, wcfg))
            history.append(rec)
            bar.set_postfix(train=f"{rec['train_nll']:.3f}", val=f"{rec.get('val_nll', float('nan')):.3f}")
            score = rec.get("val_nll", rec["train_nll"])
            if score < best["val_nll"]:
                best = {"val_nll": score, **rec}
                save_checkpoint(out, {
                    "format": CHECKPOINT_FORMAT, "state_dict": model.state_dict(),
                    "model_config": model_config.to_dict(), "window_config": asdict(wcfg),
                    "train_config": {k: v for k, v in asdict(config).items() if k != "windows"},
                    "baseline_scales": scales, "metrics": best, "history": history,
                    "parameters": parameter_count(model), "meta": meta})
    bar.close()
    # the last history entries after the best step are recorded too
    ck = read_torch(out, "world-model checkpoint")
    ck["history"] = history
    ck["train_wall_s"] = time.perf_counter() - t0
    if config.calibrate and len(va_rows):
        from agents.world_model.calibrate import calibrate

        model.load_state_dict(ck["state_dict"])
        model.eval()
        fit = calibrate(model, ds, wcfg, config.val_every)
        ck["temperature"], ck["calibration"] = fit["temperature"], fit
    save_checkpoint(out, ck)
    return {"best": best, "history": history, "parameters": parameter_count(model),
            "train_wall_s": ck["train_wall_s"], **meta}
