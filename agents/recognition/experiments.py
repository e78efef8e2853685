"""The recogniser's results table, the intention experiment and the shipped checkpoint, each one command.

``run_experiments`` generates the skeleton dataset and compares every model (HGNN-MSTF, HGNN-SPA,
HGNN-TEM, ST-GCN, MLP) under one protocol (``ExperimentConfig``): a validation split by subject inside
each split's training subjects, the same small grid of (width, lr) per model, early stopping on the
validation accuracy, the chosen setting trained with 3 seeds, the test split evaluated once per run
at the end; beside the table, the accuracy against training-set size and against visibility, and
HGNN-MSTF on fewer views. It writes ``docs/recognition/results.json``, ``results.md``, learning curves
and the confusion matrices. Runs are resumable: a finished run is read back, an interrupted one continues
from its checkpoint.

``intention_experiment`` stages scenes for context-dependent intention: the generator cannot place its
subject in the town (it stages in front of the bus on bare ground), so each recorded sequence is given
a position sampled inside a region of the town map (bus stop platform, crosswalk, sidewalk), detected
with Gaussian noise, and the recognised action is combined with the region (``PedestrianIntent``). Every
wave is staged twice, on the platform and on a crosswalk: the same motion must read as a pickup request
in one place and a yield request in the other.

``ship_checkpoint`` trains the shipped ``assets/recognition/hgnn_mstf.pt`` on a dataset of its own and
evaluates it on a fresh dataset (new subjects).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import time
from concurrent.futures import as_completed
from pathlib import Path
from typing import Any

import numpy as np

from agents.recognition.data import PROTOCOLS, InputConfig
from agents.recognition.models import MODEL_NAMES
from agents.worker_pool import worker_pool
from unicve_sim.io import atomic_write_json, atomic_write_text
from unicve_sim.validation import check_fields

MODEL_LABELS = {"hgnn_mstf": "HGNN-MSTF", "hgnn_spa": "HGNN-SPA", "hgnn_tem": "HGNN-TEM", "stgcn": "ST-GCN",
                "mlp": "MLP"}
PROTOCOL_LABELS = {"cross_subject": "cross-subject", "cross_view": "cross-view"}
#: the view ablations: the input views HGNN-MSTF reads instead of the three cameras and the 3D skeleton
VIEW_ABLATIONS = {"cameras_only": {"use_3d": False}, "skeleton_3d_only": {"camera_views": ()}}
VIEW_ABLATION_LABELS = {"cameras_only": "HGNN-MSTF, the three camera views only (no 3D skeleton)",
                        "skeleton_3d_only": "HGNN-MSTF, the 3D skeleton only (no camera view)"}


@dataclasses.dataclass(frozen=True)
class ExperimentConfig:
    """The results table's protocol: the same for every model.

    Dataset: ``samples`` sequences (balanced over 8 classes) of ``subjects`` subjects, 40 frames at 10 Hz,
    generator seed ``data_seed``, with the generator's default noise, dropout, night and occluders.

    Protocol, per split (cross-subject, cross-view): every ``val_every``-th subject among the split's
    training subjects is held out as the validation set (by subject, inside the training rows); each
    model is trained once per point of the same grid (``widths`` x ``lrs``, seed ``seeds[0]``) for at
    most ``max_epochs`` epochs, keeping the weights of its best validation epoch and stopping after
    ``patience`` epochs without a better one; the grid point with the best validation accuracy is
    trained with every seed, and only then is the test split evaluated, once per run. Every model gets
    random batches (or, with ``group_by_views``, batches of sequences seen in the same views) for every
    model alike; no data augmentation for any model.
    For the MLP ``width`` sets the hidden layer size (``mlp_per_width`` x width).

    Beside the table: the size curve (``size_curve``), HGNN-MSTF trained on fewer views
    (``view_ablations``, with the finals) and the test accuracy by visibility (``visibility_table``).
    """

    samples: int = 1600
    subjects: int = 40
    data_seed: int = 0
    seeds: tuple[int, ...] = (0, 1, 2)
    models: tuple[str, ...] = MODEL_NAMES
    protocols: tuple[str, ...] = PROTOCOLS
    max_epochs: int = 60
    patience: int = 10
    batch_size: int = 32
    widths: tuple[int, ...] = (16, 32)
    lrs: tuple[float, ...] = (0.05, 0.1)
    val_every: int = 4
    mlp_per_width: int = 8
    group_by_views: bool = False  # view-grouped batches: faster HGNN epochs, but they unsettle ST-GCN's norms
    timing_repeats: int = 50
    # accuracy against training-set size: cross-subject, each model at its chosen (width, lr), seed seeds[0],
    # on datasets of 2 x size sequences (half of the subjects train); () skips it
    sizes: tuple[int, ...] = (800, 3200, 12800)
    size_models: tuple[str, ...] = ("hgnn_mstf", "stgcn", "mlp")
    size_max_epochs: int = 25
    size_patience: int = 0  # 0: the whole cosine schedule, the best validation epoch kept
    # multi-view fusion ablated: HGNN-MSTF at its chosen (width, lr), every seed and protocol, on fewer views
    view_ablations: tuple[str, ...] = ("cameras_only", "skeleton_3d_only")

    def __post_init__(self) -> None:
        check_fields(self)
        for m in self.models:
            if m not in MODEL_NAMES:
                raise ValueError(f"unknown model {m!r}; valid: {', '.join(MODEL_NAMES)}")
        for p in self.protocols:
            if p not in PROTOCOLS:
                raise ValueError(f"unknown protocol {p!r}; valid: {', '.join(PROTOCOLS)}")
        for f in ("seeds", "widths", "lrs", "models", "protocols"):
            if not getattr(self, f):
                raise ValueError(f"ExperimentConfig.{f} must not be empty")
        for f in ("max_epochs", "batch_size", "val_every", "samples", "subjects", "mlp_per_width"):
            if not (isinstance(getattr(self, f), int) and getattr(self, f) > 0):
                raise ValueError(f"ExperimentConfig.{f} must be a positive int, got {getattr(self, f)!r}")
        for v in self.view_ablations:
            if v not in VIEW_ABLATIONS:
                raise ValueError(f"unknown view ablation {v!r}; valid: {', '.join(VIEW_ABLATIONS)}")
        if self.view_ablations and "hgnn_mstf" not in self.models:
            raise ValueError("view_ablations ablate HGNN-MSTF, which is not among the models compared")
        for m in self.size_models:
            if m not in self.models:
                raise ValueError(f"size_models names {m!r}, which is not among the models compared {self.models!r}")
        for n in self.sizes:
            if not (isinstance(n, int) and n > 0 and n % 4 == 0):
                raise ValueError(f"ExperimentConfig.sizes must be positive multiples of 4, got {n!r}")
        for f in ("size_max_epochs", "size_patience"):
            if not (isinstance(getattr(self, f), int) and getattr(self, f) >= 0):
                raise ValueError(f"ExperimentConfig.{f} must be a non-negative int, got {getattr(self, f)!r}")
        if self.val_every < 2:
            raise ValueError(f"ExperimentConfig.val_every must be at least 2 (some subjects train), got {self.val_every!r}")

    @classmethod
    def quick(cls) -> ExperimentConfig:
        """A tiny end-to-end check of the pipeline (numbers meaningless)."""
        return cls(samples=96, subjects=8, seeds=(0, 1), max_epochs=2, patience=1, widths=(8,), lrs=(0.05,),
                   timing_repeats=3, sizes=(24, 48), size_max_epochs=2, size_patience=1)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def grid(self) -> list[tuple[int, float]]:
        return [(w, lr) for w in self.widths for lr in self.lrs]


def validation_rows(arrays: dict[str, np.ndarray], train_rows: np.ndarray, every: int) -> tuple[np.ndarray, np.ndarray]:
    """(fit rows, validation rows): every ``every``-th subject of the training rows validates."""
    subjects = np.unique(arrays["subject"][train_rows])
    val_subjects = subjects[every - 1::every]
    is_val = np.isin(arrays["subject"][train_rows], val_subjects)
    return train_rows[~is_val], train_rows[is_val]


def ensure_dataset(out_dir: Path, samples: int, seed: int, subjects: int, **options: Any) -> Path:
    """Generate the dataset unless an identical one is already there."""
    from unicve_sim.datasets.skeletons import META_NAME, generate_skeleton_dataset

    meta_path = out_dir / META_NAME
    if meta_path.is_file():
        cfg = json.loads(meta_path.read_text()).get("config", {})
        if cfg.get("samples") == samples and cfg.get("seed") == seed and cfg.get("subjects") == subjects \
                and all(cfg.get(k) == v for k, v in options.items()):
            return out_dir
    generate_skeleton_dataset(out_dir, samples=samples, seed=seed, subjects=subjects, **options)
    return out_dir


def _spec(base: dict[str, Any], rows: dict[str, list[int]], root: Path, p: str, m: str, seed: int, width: int,
          lr: float, stage: str) -> dict[str, Any]:
    """One run's specification: the shared settings, its rows, and a run directory named by its settings."""
    return {**base, "protocol": p, "model": m, "seed": seed, "width": width, "lr": lr, "stage": stage,
            "fit_rows": rows["fit"], "val_rows": rows["val"], "test_rows": rows["test"],
            "run_dir": str(root / p / m / f"w{width}_lr{lr:g}_seed{seed}")}


def _view_ablation_spec(spec: dict[str, Any], ablation: str) -> dict[str, Any]:
    """``spec`` trained on the views of ``ablation`` instead of all of them, in a run directory of its own."""
    run_dir = Path(spec["run_dir"])
    return {**spec, "input": VIEW_ABLATIONS[ablation], "view_ablation": ablation,
            "run_dir": str(run_dir.parent.with_name(f"{run_dir.parent.name}+{ablation}") / run_dir.name)}


def size_curve(cfg: ExperimentConfig, out: Path, chosen: dict[str, dict[str, dict[str, Any]]], jobs: int,
               progress: bool) -> dict[str, Any]:
    """Cross-subject test accuracy against the number of training sequences (``cfg.sizes``).

    Each size n is a dataset of its own, 2 n sequences by the same 40 subjects (generator seed
    ``data_seed``), split like the table's (half of the subjects train, every ``val_every``-th of those
    validates); each of ``size_models`` is trained once (seed ``seeds[0]``) at the (width, lr) the table's
    validation chose, ``size_max_epochs`` epochs (early stop after ``size_patience`` without a better
    validation accuracy; 0: never), keeping the best validation epoch, and tested once."""
    from tqdm import tqdm

    from agents.recognition.data import load_dataset, split_rows

    base = {"max_epochs": cfg.size_max_epochs, "patience": cfg.size_patience, "batch_size": cfg.batch_size,
            "mlp_per_width": cfg.mlp_per_width, "group_by_views": cfg.group_by_views}
    specs, shapes = [], {}
    for n in cfg.sizes:
        samples = 2 * n
        data_dir = ensure_dataset(out / f"data_{samples}_s{cfg.data_seed}", samples, cfg.data_seed, cfg.subjects)
        arrays, meta = load_dataset(data_dir)
        train_rows, test_rows = split_rows(arrays, meta, "cross_subject")
        fit, val = validation_rows(arrays, train_rows, cfg.val_every)
        rows = {"fit": fit.tolist(), "val": val.tolist(), "test": test_rows.tolist()}
        shapes[n] = {"train_rows": len(train_rows), "fit_rows": len(fit), "val_rows": len(val), "test_rows": len(test_rows)}
        for m in cfg.size_models:
            c = chosen["cross_subject"][m]
            specs.append(_spec({**base, "data": str(data_dir)}, rows, out / "sizes" / f"{samples}_s{cfg.data_seed}",
                               "cross_subject", m, cfg.seeds[0], c["width"], c["lr"], "final"))
    bar = tqdm(total=len(specs), desc="size curve runs", unit="run", disable=not progress)
    runs = _run_all(specs, jobs, bar)
    bar.close()
    table = []
    for n, spec_n in zip([n for n in cfg.sizes for _ in cfg.size_models], specs):
        r = next(q for q in runs if q["run_dir"] == spec_n["run_dir"])
        table.append({"size": n, **shapes[n], "model": r["model"], "width": r["width"], "lr": r["lr"],
                      "accuracy": r["accuracy"], "val_accuracy": r["val_accuracy"], "best_epoch": r["best_epoch"],
                      "epochs_run": r["epochs_run"], "train_seconds": r["train_seconds"],
                      "best_epoch_train_acc": r["history"][r["best_epoch"] - 1]["train_acc"]})
    plot = {"x": list(cfg.sizes), "xlabel": "training sequences (cross-subject; log scale)", "logx": True,
            "ylabel": "test accuracy", "title": "Accuracy against training-set size (one seed each)",
            "series": {MODEL_LABELS[m]: [next(t["accuracy"] for t in table if t["size"] == n and t["model"] == m)
                                         for n in cfg.sizes] for m in cfg.size_models}}
    return {"table": table, "plot": plot, "runs_trained": int(sum(r["trained_now"] for r in runs)),
            "settings": {k: getattr(cfg, k) for k in ("sizes", "size_models", "size_max_epochs", "size_patience")}}


def visibility_table(runs: list[dict[str, Any]], arrays: dict[str, np.ndarray], test_rows: dict[str, list[int]],
                     models: tuple[str, ...], bins: int = 4) -> dict[str, Any]:
    """Test accuracy of the final runs by how much of the pedestrian the cameras saw.

    A sequence's visibility is the fraction of its (camera, frame, joint) entries observed, the
    quantity the dataset summary reports over all sequences; the test rows of each protocol are cut at
    its quantiles into ``bins`` equal-count bins. The composition says why the fraction is low: how
    many of the three cameras see a pedestrian at all, and how much of the body a camera that sees it
    observes."""
    out: dict[str, Any] = {"protocols": {}}
    for p, rows in test_rows.items():
        vis = arrays["visible"][np.asarray(rows)]  # (N, cameras, T, V)
        frac = vis.mean(axis=(1, 2, 3))
        seen = vis.any(axis=(2, 3))  # (N, cameras)
        within = vis.mean(axis=(2, 3))[seen]
        edges = np.quantile(frac, np.linspace(0.0, 1.0, bins + 1))
        which = np.clip(np.searchsorted(edges, frac, side="right") - 1, 0, bins - 1)
        per_model = {}
        for m in models:
            correct = np.array([r["test_correct"] for r in runs if r["protocol"] == p and r["model"] == m], float)
            if correct.size == 0:
                continue
            per_model[m] = [float(correct[:, which == b].mean()) for b in range(bins)]  # mean over seeds and rows
        out["protocols"][p] = {
            "edges": edges.tolist(), "counts": np.bincount(which, minlength=bins).tolist(),
            "bin_mean_visibility": [float(frac[which == b].mean()) for b in range(bins)],
            "accuracy": per_model,
            "composition": {"mean_visibility": float(frac.mean()),
                            "cameras_seeing": {str(k): int(v) for k, v in
                                               zip(*np.unique(seen.sum(axis=1), return_counts=True))},
                            "within_seen_camera_visibility": float(within.mean()) if within.size else 0.0}}
    p0 = "cross_subject" if "cross_subject" in out["protocols"] else next(iter(out["protocols"]))
    v = out["protocols"][p0]
    out["plot"] = {"x": v["bin_mean_visibility"], "xlabel": "visible fraction of (camera, frame, joint) entries "
                   "(bin mean)", "logx": False, "ylabel": "test accuracy",
                   "title": f"Accuracy against visibility, {PROTOCOL_LABELS[p0]} (quartile bins, mean over seeds)",
                   "series": {MODEL_LABELS[m]: a for m, a in v["accuracy"].items()}}
    return out


def _save_figure(fig, path: Path) -> Path:
    """Write a matplotlib figure as a PNG, atomically, and close it."""
    import io

    import matplotlib.pyplot as plt

    from unicve_sim.io import atomic_path

    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        tmp.write_bytes(buf.getvalue())
    return path


def plot_lines(spec: dict[str, Any], path: Path) -> Path:
    """One line per series over ``spec['x']`` (the size and visibility curves)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=110)
    for name, ys in spec["series"].items():
        ax.plot(spec["x"], ys, "o-", lw=1.2, ms=4, label=name)
    if spec.get("logx"):
        ax.set_xscale("log")
        ax.set_xticks(spec["x"], [f"{x:,}" for x in spec["x"]])
    ax.set_xlabel(spec["xlabel"])
    ax.set_ylabel(spec["ylabel"])
    ax.set_title(spec["title"], fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save_figure(fig, path)


def _run_one(spec: dict[str, Any]) -> dict[str, Any]:
    """One training run: train (or read back) with validation-based early stopping; test only if asked."""
    import torch

    from agents.recognition.data import load_dataset, tensor_set
    from agents.recognition.evaluate import predict, summarise
    from agents.recognition.models import ModelConfig, parameter_count
    from agents.recognition.train import FINAL, TrainConfig, load_bundle, train

    torch.set_num_threads(1)
    run_dir = Path(spec["run_dir"])
    icfg = InputConfig(**spec.get("input", {}))
    arrays, meta = load_dataset(spec["data"])
    classes = list(meta["classes"])
    width = spec["width"]
    extra = {"mlp_hidden": spec["mlp_per_width"] * width} if spec["model"] == "mlp" else {}
    mcfg = ModelConfig(name=spec["model"], in_channels=icfg.in_channels, num_views=icfg.num_views,
                       num_frames=int(arrays["joints3d"].shape[1]), num_classes=len(classes), width=width, **extra)
    tcfg = TrainConfig(epochs=spec["max_epochs"], batch_size=spec["batch_size"], lr=spec["lr"], seed=spec["seed"],
                       patience=spec["patience"], group_by_views=spec["group_by_views"])
    t0 = time.perf_counter()
    final = run_dir / FINAL
    bundle = None
    if final.is_file():
        model, _, bundle = load_bundle(final)
        if bundle.get("train_config") != tcfg.to_dict() or bundle.get("model_config") != mcfg.to_dict():
            bundle = None
    if bundle is None:
        fit = tensor_set(arrays, np.asarray(spec["fit_rows"]), icfg)
        val = tensor_set(arrays, np.asarray(spec["val_rows"]), icfg)
        res = train(fit, None, mcfg, tcfg, run_dir, icfg, classes, progress=False, val_set=val,
                    meta={"protocol": spec["protocol"], "data": spec["data"]})
        model, history, best_epoch, best_val = res.model, res.history, res.best_epoch, res.best_val_accuracy
    else:
        history, best_epoch, best_val = bundle["history"], bundle["best_epoch"], bundle["best_val_accuracy"]
    out = {k: spec[k] for k in ("model", "protocol", "seed", "width", "lr", "stage")}
    out["view_ablation"] = spec.get("view_ablation")
    out.update({"best_epoch": best_epoch, "val_accuracy": best_val, "epochs_run": len(history),
                "history": history, "fit_rows": len(spec["fit_rows"]), "val_rows": len(spec["val_rows"]),
                "parameters": parameter_count(model), "train_seconds": float(sum(h["seconds"] for h in history)),
                "wall_seconds": time.perf_counter() - t0, "trained_now": bundle is None, "run_dir": str(run_dir)})
    if spec["stage"] == "final":  # the test split, once, with the weights the validation set chose
        te = tensor_set(arrays, np.asarray(spec["test_rows"]), icfg)
        probs, labels = predict(model, te)
        ev = summarise(probs, labels, classes)
        out.update({"accuracy": ev["accuracy"], "confusion": ev["confusion"],
                    "per_class_accuracy": ev["per_class_accuracy"], "test_rows": len(spec["test_rows"]),
                    "test_correct": (probs.argmax(axis=1) == labels).tolist()})
    return out


def _run_all(specs: list[dict[str, Any]], jobs: int, bar) -> list[dict[str, Any]]:
    if jobs == 1:
        out = []
        for spec in specs:
            out.append(_run_one(spec))
            bar.update(1)
        return out
    import multiprocessing as mp

    env_threads = os.environ.get("OMP_NUM_THREADS")
    os.environ["OMP_NUM_THREADS"] = "1"
    try:
        with worker_pool(jobs, mp_context=mp.get_context("spawn")) as pool:
            futures = [pool.submit(_run_one, spec) for spec in specs]
            out = []
            for f in as_completed(futures):
                out.append(f.result())
                bar.update(1)
            return out
    finally:
        if env_threads is None:
            os.environ.pop("OMP_NUM_THREADS", None)
        else:
            os.environ["OMP_NUM_THREADS"] = env_threads


def _timing(models: tuple[str, ...], data_dir: Path, widths: dict[str, int], repeats: int) -> dict[str, dict[str, float]]:
    """Parameters and CPU seconds per sequence (batch 1, one thread) of each architecture at its width."""
    import torch

    from agents.recognition.data import load_dataset, tensor_set
    from agents.recognition.evaluate import inference_time, median_time
    from agents.recognition.inference import TracedRecogniser
    from agents.recognition.models import ModelConfig, build_model, parameter_count

    icfg = InputConfig()
    arrays, meta = load_dataset(data_dir)
    one = tensor_set(arrays, np.arange(8), icfg)
    out = {}
    for name in models:
        torch.manual_seed(0)
        extra = {"mlp_hidden": widths[f"{name}_mlp_hidden"]} if name == "mlp" else {}
        model = build_model(ModelConfig(name=name, in_channels=icfg.in_channels, num_views=icfg.num_views,
                                        num_frames=int(arrays["joints3d"].shape[1]),
                                        num_classes=len(meta["classes"]), width=widths[name], **extra)).eval()
        out[name] = {"parameters": parameter_count(model), "width": widths[name],
                     "cpu_ms_per_sequence": 1e3 * inference_time(model, one.x[:1], one.mask[:1], repeats),
                     "cpu_ms_per_sequence_batch8": 1e3 * inference_time(model, one.x, one.mask, repeats) / 8}
        traced = TracedRecogniser(model)
        torch.set_num_threads(1)
        out[name]["cpu_ms_per_sequence_traced"] = 1e3 * median_time(
            lambda f=traced: f(one.x[:1], one.mask[:1]), repeats)
    return out


def run_experiments(cfg: ExperimentConfig = ExperimentConfig(), out_dir: str | Path = "out/recognition",
                    docs_dir: str | Path = "docs/recognition", jobs: int = 1, progress: bool = True,
                    intention: bool = True) -> dict[str, Any]:
    """Tune on validation, train every seed, test once; write results.json, results.md and plots."""
    from tqdm import tqdm

    from agents.recognition.data import load_dataset, split_rows
    from agents.recognition.evaluate import plot_confusion

    if jobs <= 0:
        raise ValueError(f"jobs must be positive, got {jobs!r}")
    out, docs = Path(out_dir), Path(docs_dir)
    t_start = time.perf_counter()
    data_dir = ensure_dataset(out / f"data_{cfg.samples}_s{cfg.data_seed}", cfg.samples, cfg.data_seed, cfg.subjects)
    arrays, meta = load_dataset(data_dir)
    classes = list(meta["classes"])
    rows = {}
    for p in cfg.protocols:
        train_rows, test_rows = split_rows(arrays, meta, p)
        fit, val = validation_rows(arrays, train_rows, cfg.val_every)
        rows[p] = {"fit": fit.tolist(), "val": val.tolist(), "test": test_rows.tolist()}
    base = {"data": str(data_dir), "max_epochs": cfg.max_epochs, "patience": cfg.patience,
            "batch_size": cfg.batch_size, "mlp_per_width": cfg.mlp_per_width, "group_by_views": cfg.group_by_views}

    def spec(p: str, m: str, seed: int, width: int, lr: float, stage: str) -> dict[str, Any]:
        return _spec(base, rows[p], out / "runs" / f"{cfg.samples}_s{cfg.data_seed}", p, m, seed, width, lr, stage)

    grid = cfg.grid()
    tuning = [spec(p, m, cfg.seeds[0], w, lr, "tune") for p in cfg.protocols for m in cfg.models for w, lr in grid]
    bar = tqdm(total=len(tuning) + len(cfg.protocols) * len(cfg.models) * len(cfg.seeds), desc="recognition runs",
               unit="run", disable=not progress)
    tuned = _run_all(tuning, jobs, bar)
    chosen: dict[str, dict[str, dict[str, Any]]] = {p: {} for p in cfg.protocols}
    for p in cfg.protocols:
        for m in cfg.models:
            cands = [r for r in tuned if r["protocol"] == p and r["model"] == m]
            cands.sort(key=lambda r: grid.index((r["width"], r["lr"])))
            best = max(cands, key=lambda r: r["val_accuracy"])  # first grid point wins a tie
            chosen[p][m] = {"width": best["width"], "lr": best["lr"],
                            "grid": [{"width": r["width"], "lr": r["lr"], "val_accuracy": r["val_accuracy"],
                                      "best_epoch": r["best_epoch"], "epochs_run": r["epochs_run"]} for r in cands]}
    finals = [spec(p, m, s, chosen[p][m]["width"], chosen[p][m]["lr"], "final")
              for p in cfg.protocols for m in cfg.models for s in cfg.seeds]
    # the view ablations ride with the finals: HGNN-MSTF's chosen setting on fewer views
    finals += [_view_ablation_spec(f, a) for a in cfg.view_ablations for f in finals if f["model"] == "hgnn_mstf"]
    bar.total += len(finals) - len(cfg.protocols) * len(cfg.models) * len(cfg.seeds)
    runs = _run_all(finals, jobs, bar)  # the seed-0 final run reads back its tuning run's weights
    bar.close()
    ablated = [r for r in runs if r["view_ablation"]]
    runs = [r for r in runs if not r["view_ablation"]]
    sizes = (size_curve(cfg, out, chosen, jobs, progress)
             if cfg.sizes and cfg.size_models and "cross_subject" in chosen else None)
    train_wall = time.perf_counter() - t_start
    widths = {m: chosen[cfg.protocols[0]][m]["width"] for m in cfg.models}
    if "mlp" in cfg.models:
        widths["mlp_mlp_hidden"] = cfg.mlp_per_width * widths["mlp"]
    timing = _timing(cfg.models, data_dir, widths, cfg.timing_repeats)
    table: dict[str, dict[str, Any]] = {}
    plots = {}
    for p in cfg.protocols:
        table[p] = {}
        for m in cfg.models:
            rs = sorted((r for r in runs if r["protocol"] == p and r["model"] == m), key=lambda r: r["seed"])
            acc = np.array([r["accuracy"] for r in rs])
            conf = np.sum([np.array(r["confusion"]) for r in rs], axis=0)
            table[p][m] = {"accuracy_mean": float(acc.mean()),
                           "accuracy_std": float(acc.std(ddof=1)) if len(acc) > 1 else 0.0,
                           "accuracies": acc.tolist(), "seeds": [r["seed"] for r in rs],
                           "val_accuracies": [r["val_accuracy"] for r in rs],
                           "best_epochs": [r["best_epoch"] for r in rs], "epochs_run": [r["epochs_run"] for r in rs],
                           "fit_rows": rs[0]["fit_rows"], "val_rows": rs[0]["val_rows"], "test_rows": rs[0]["test_rows"],
                           "parameters": rs[0]["parameters"], "chosen": chosen[p][m],
                           "confusion_summed_over_seeds": conf.tolist(),
                           "train_seconds_mean": float(np.mean([r["train_seconds"] for r in rs])),
                           "best_epoch_train_acc_mean": float(np.mean([r["history"][r["best_epoch"] - 1]["train_acc"]
                                                                       for r in rs]))}
            path = docs / "confusion" / f"{p}_{m}.png"
            plot_confusion(conf, classes, path, f"{MODEL_LABELS[m]}, {PROTOCOL_LABELS[p]} (sum over {len(rs)} seeds): "
                                                f"{acc.mean():.3f} +- {table[p][m]['accuracy_std']:.3f}")
            plots[f"{p}/{m}"] = str(path)
        plots[f"{p}/curves"] = str(plot_curves([r for r in runs if r["protocol"] == p], docs / "curves" / f"{p}.png",
                                               PROTOCOL_LABELS[p]))
    visibility = visibility_table(runs, arrays, {p: rows[p]["test"] for p in cfg.protocols}, cfg.models)
    plots["visibility"] = str(plot_lines(visibility["plot"], docs / "curves" / "visibility.png"))
    if sizes is not None:
        plots["sizes"] = str(plot_lines(sizes["plot"], docs / "curves" / "sizes.png"))
    view_ablations = {p: {a: [r["accuracy"] for r in sorted(ablated, key=lambda r: r["seed"])
                             if r["protocol"] == p and r["view_ablation"] == a] for a in cfg.view_ablations}
                      for p in cfg.protocols}
    for r in runs + ablated:
        r.pop("test_correct")
    result = {"config": cfg.to_dict(), "dataset": {"dir": str(data_dir), "seed": cfg.data_seed,
                                                   "samples": cfg.samples, "subjects": cfg.subjects,
                                                   "frames": meta["frames"], "fps": meta["fps"],
                                                   "visible_fraction": meta["counts"]["visible_fraction"],
                                                   "splits": meta["splits"], "generator_config": meta["config"]},
              "classes": classes, "table": table, "models": timing, "plots": plots,
              "training_wall_seconds": train_wall,
              "runs_trained_in_this_invocation": int(sum(r["trained_now"] for r in tuned + runs + ablated)
                                                     + (sizes["runs_trained"] if sizes else 0)),
              "sum_of_run_training_seconds": float(sum(r["train_seconds"] for r in tuned)
                                                   + sum(r["train_seconds"] for r in runs if r["seed"] != cfg.seeds[0])),
              "tuning_runs": sorted(({k: v for k, v in r.items() if k != "history"} for r in tuned),
                                    key=lambda r: (r["protocol"], r["model"], r["width"], r["lr"])),
              "runs": sorted(runs, key=lambda r: (r["protocol"], r["model"], r["seed"])),
              "visibility": visibility, "sizes": sizes, "view_ablations": view_ablations,
              "view_ablation_runs": sorted(({k: v for k, v in r.items() if k != "history"} for r in ablated),
                                           key=lambda r: (r["protocol"], r["view_ablation"], r["seed"]))}
    if intention:
        from agents.recognition.intent import default_checkpoint

        if default_checkpoint().is_file():
            result["intention"] = intention_experiment(out / "intent", json_path=docs / "intent.json")
    result["wall_seconds"] = time.perf_counter() - t_start
    atomic_write_json(docs / "results.json", result)
    atomic_write_text(docs / "results.md", results_markdown(result))
    return result


def plot_curves(runs: list[dict[str, Any]], path: Path, title: str) -> Path:
    """Validation (solid) and training (dotted) accuracy per epoch of every final run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 4.2), dpi=110)
    colours = {}
    for r in sorted(runs, key=lambda r: (r["model"], r["seed"])):
        h = r["history"]
        ep = [row["epoch"] for row in h]
        c = colours.setdefault(r["model"], f"C{len(colours)}")
        label = f"{MODEL_LABELS[r['model']]} (w{r['width']}, lr {r['lr']:g})" if r["seed"] == min(
            q["seed"] for q in runs if q["model"] == r["model"]) else None
        ax.plot(ep, [row["val_acc"] for row in h], color=c, lw=1.2, label=label)
        ax.plot(ep, [row["train_acc"] for row in h], color=c, lw=0.8, ls=":")
        ax.plot([r["best_epoch"]], [r["val_accuracy"]], "o", color=c, ms=3)
    ax.set_xlabel("epoch")
    ax.set_ylabel("accuracy")
    ax.set_title(f"{title}: validation (solid, dot = kept epoch) and training (dotted)", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return _save_figure(fig, path)


def _fmt_pct(mean: float, std: float) -> str:
    return f"{100 * mean:.1f} +- {100 * std:.1f}"


def results_markdown(result: dict[str, Any]) -> str:
    cfg = result["config"]
    ds = result["dataset"]
    protos = cfg["protocols"]
    grouping = ("batches group sequences seen in the same views, for every model" if cfg.get("group_by_views", True)
                else "random batches")
    lines = ["# Pedestrian behaviour recognition: results", "",
             ("Generated by `unicve-sim recognise experiments` (agents/recognition/experiments.py). These numbers are on "
             "the simulator's own 8-class skeleton dataset; they are not comparable with NTU RGB+D results."), "",
             (f"Dataset: {ds['samples']} sequences (8 balanced classes), {ds['subjects']} subjects, {ds['frames']} frames "
             f"at {ds['fps']:g} Hz, generator seed {ds['seed']}, detector noise, dropped joints, night and occluders "
             f"as the generator's defaults (visible fraction of joint-view entries {ds['visible_fraction']:.2f}). "
             f"Cross-subject: test subjects {ds['splits']['cross_subject']['test_subjects'][:6]}... (odd ids); "
             f"cross-view: train bearing buckets {ds['splits']['cross_view']['train_views']}, test "
             f"{ds['splits']['cross_view']['test_views']}."), "",
             (f"Protocol (the same for every model): every {cfg['val_every']}th training subject is held out for "
              f"validation; each model is trained on the grid width {list(cfg['widths'])} x lr {list(cfg['lrs'])} "
              f"(seed {cfg['seeds'][0]}; the same {len(cfg['widths']) * len(cfg['lrs'])} runs for every model), at most "
              f"{cfg['max_epochs']} epochs, keeping the best validation epoch's weights and stopping after "
              f"{cfg['patience']} epochs without a better one; the best grid point is trained with seeds "
              f"{list(cfg['seeds'])} and the test split is evaluated once per run, after training. SGD momentum 0.9, "
              f"weight decay 4e-4, one warm-up epoch then cosine decay over {cfg['max_epochs']} epochs, batch "
              f"{cfg['batch_size']} ({grouping}), no data "
              f"augmentation for any model, one CPU thread per run. Width: channels of the graph models' first "
              f"layers (x2 in the last); the MLP's hidden size is {cfg['mlp_per_width']} x width. Accuracy: mean +- "
              f"sample std over seeds."), "",
             "| model | " + " | ".join(f"{PROTOCOL_LABELS[p]} acc. (%)" for p in protos) +
             " | chosen (width, lr) | parameters | CPU ms / sequence (batch 1) | same, traced | CPU ms / seq. (batch 8) |",
             "|---|" + "---|" * len(protos) + "---|---|---|---|---|"]
    for m in cfg["models"]:
        cells = [_fmt_pct(result["table"][p][m]["accuracy_mean"], result["table"][p][m]["accuracy_std"]) for p in protos]
        chosen = "; ".join(f"{result['table'][p][m]['chosen']['width']}, {result['table'][p][m]['chosen']['lr']:g}"
                           for p in protos)
        t = result["models"][m]
        lines.append(f"| {MODEL_LABELS[m]} | " + " | ".join(cells) + f" | {chosen} |"
                     f" {result['table'][protos[0]][m]['parameters']:,} | {t['cpu_ms_per_sequence']:.1f} |"
                     f" {t['cpu_ms_per_sequence_traced']:.1f} | {t['cpu_ms_per_sequence_batch8']:.1f} |")
    lines += ["", ("CPU ms: median thread CPU time of one forward pass, one torch thread, at the width chosen for "
                   f"{PROTOCOL_LABELS[protos[0]]}; traced: the frozen TorchScript graph the intention module runs "
                   "(agents/recognition/inference.py)."), "",
              ("Per run (test accuracy; validation accuracy and the epoch kept; epochs run; training accuracy at the "
               "kept epoch; training time):"), ""]
    for p in protos:
        for m in cfg["models"]:
            r = result["table"][p][m]
            per = ", ".join(f"{100 * a:.1f} (val {100 * v:.1f} @ {e}/{n})" for a, v, e, n in
                            zip(r["accuracies"], r["val_accuracies"], r["best_epochs"], r["epochs_run"]))
            lines.append(f"- {PROTOCOL_LABELS[p]}, {MODEL_LABELS[m]}: {per}; fit/val/test rows {r['fit_rows']}/"
                         f"{r['val_rows']}/{r['test_rows']}, train acc. {100 * r['best_epoch_train_acc_mean']:.1f}, "
                         f"{r['train_seconds_mean']:.0f} s a run")
    lines += ["", f"Validation accuracy of every grid point (seed {cfg['seeds'][0]}):", ""]
    for p in protos:
        for m in cfg["models"]:
            g = result["table"][p][m]["chosen"]["grid"]
            lines.append(f"- {PROTOCOL_LABELS[p]}, {MODEL_LABELS[m]}: " + ", ".join(
                f"w{x['width']}/lr {x['lr']:g}: {100 * x['val_accuracy']:.1f} (@{x['best_epoch']}/{x['epochs_run']})"
                for x in g))
    lines += ["", "Learning curves: " + ", ".join(f"`{result['plots'][f'{p}/curves']}`" for p in protos)
              + "; confusion matrices (summed over seeds): `docs/recognition/confusion/<protocol>_<model>.png`.", "",
              (f"Runs trained by this invocation: {result['runs_trained_in_this_invocation']} (the others were read back "
               f"from their run directories); whole command {result.get('wall_seconds', result['training_wall_seconds']) / 60:.1f} "
               f"min; sum over all runs of their training time: {result['sum_of_run_training_seconds'] / 60:.1f} min."), ""]
    if any(result.get("view_ablations", {}).values()):
        lines += ablation_markdown(result)
    if result.get("visibility"):
        lines += visibility_markdown(result["visibility"], cfg["models"])
    if result.get("sizes"):
        lines += sizes_markdown(result["sizes"])
    if "intention" in result:
        lines += intention_markdown(result["intention"])
    return "\n".join(lines) + "\n"


def ablation_markdown(result: dict[str, Any]) -> list[str]:
    """The paper's parts taken out of HGNN-MSTF, each at the setting validation chose for the full model."""
    cfg, protos, table = result["config"], result["config"]["protocols"], result["table"]
    rows = [("HGNN-MSTF (spatial, temporal and spatiotemporal branches; 3 cameras + 3D)",
             [table[p]["hgnn_mstf"]["accuracies"] for p in protos])]
    rows += [(f"{MODEL_LABELS[m]}: the {'spatial' if m == 'hgnn_spa' else 'temporal'} branch only (own grid point)",
              [table[p][m]["accuracies"] for p in protos]) for m in ("hgnn_spa", "hgnn_tem") if m in cfg["models"]]
    rows += [(VIEW_ABLATION_LABELS[a], [result["view_ablations"][p][a] for p in protos]) for a in cfg["view_ablations"]]
    lines = ["## Ablations", "",
             ("Test accuracy (mean +- sample std over seeds) with parts of HGNN-MSTF removed. The view ablations "
              "train HGNN-MSTF at the (width, lr) validation chose for the full model, with every seed; the "
              "branch ablations are models of the table (their own grid point). Context (the map region that turns "
              "a gesture into an intention) is ablated in the intention experiment below (gesture-only accuracy)."),
             "", "| variant | " + " | ".join(f"{PROTOCOL_LABELS[p]} acc. (%)" for p in protos) + " |",
             "|---|" + "---|" * len(protos)]
    for label, accs in rows:
        cells = [_fmt_pct(float(np.mean(a)), float(np.std(a, ddof=1)) if len(a) > 1 else 0.0) if a else "-"
                 for a in accs]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return lines + [""]


def visibility_markdown(vis: dict[str, Any], models: list[str]) -> list[str]:
    lines = ["## Accuracy against visibility", "",
             ("Test accuracy of the final runs (mean over seeds) by the visible fraction of each test sequence's "
              "(camera, frame, joint) entries, in quartile bins of the test split. Plot: "
              "`docs/recognition/curves/visibility.png`."), ""]
    for p, v in vis["protocols"].items():
        c = v["composition"]
        k = sorted(c["cameras_seeing"])
        lines += [(f"{PROTOCOL_LABELS[p]}: mean visibility {c['mean_visibility']:.2f}; test sequences seen by "
                   f"{' / '.join(k)} of the three cameras: {' / '.join(str(c['cameras_seeing'][i]) for i in k)}; a "
                   f"camera that sees the pedestrian observes {100 * c['within_seen_camera_visibility']:.0f} % of "
                   "the (frame, joint) entries."), "",
                  "| model | " + " | ".join(f"{lo:.2f}-{hi:.2f} (n = {n})" for lo, hi, n in
                                           zip(v["edges"][:-1], v["edges"][1:], v["counts"])) + " |",
                  "|---|" + "---|" * len(v["counts"])]
        for m in models:
            if m in v["accuracy"]:
                lines.append(f"| {MODEL_LABELS[m]} | " + " | ".join(f"{100 * a:.1f}" for a in v["accuracy"][m]) + " |")
        lines.append("")
    return lines


def sizes_markdown(sizes: dict[str, Any]) -> list[str]:
    st = sizes["settings"]
    lines = ["## Accuracy against training-set size", "",
             (f"Cross-subject, one seed, each model at the (width, lr) the table's validation chose; a dataset of "
              f"2 n sequences per size n (the table's subjects, half of them train), {st['size_max_epochs']} epochs "
              + (f"at most, patience {st['size_patience']}" if st["size_patience"] else "(the whole cosine schedule)")
              + ", the best validation epoch kept, the test split evaluated once. Plot: "
              "`docs/recognition/curves/sizes.png`."), "",
             ("| training sequences | model | test acc. (%) | val acc. (%) @ epoch / run | train acc. at that epoch "
              "(%) | fit / val / test rows | training time |"),
             "|---|---|---|---|---|---|---|"]
    for t in sizes["table"]:
        lines.append(f"| {t['size']:,} | {MODEL_LABELS[t['model']]} | {100 * t['accuracy']:.1f} | "
                     f"{100 * t['val_accuracy']:.1f} @ {t['best_epoch']} / {t['epochs_run']} | "
                     f"{100 * t['best_epoch_train_acc']:.1f} | {t['fit_rows']} / {t['val_rows']} / {t['test_rows']} | "
                     f"{t['train_seconds'] / 60:.1f} min |")
    return lines + [""]


# ------------------------------------------------------------------------------------- intention staging
STAGED_CASES: tuple[tuple[str, str, tuple[str, ...], str], ...] = (
    # (case, region, actions, true intention)
    ("wave at the bus stop", "bus_stop", ("wave_hail", "wave_yield"), "pickup_request"),
    ("wave on a crosswalk", "crosswalk", ("wave_hail", "wave_yield"), "yield_request"),
    ("waiting without waving at the bus stop", "bus_stop", ("stand", "look_around", "phone"), "none"),
    ("walking on the sidewalk", "sidewalk", ("walk",), "none"),
    ("crossing on a crosswalk", "crosswalk", ("cross_walk", "run_cross"), "yield_request"),
)


def _sample_in_polygon(poly: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Uniform point in a convex quadrilateral (rejection in its bounding box)."""
    from unicve_sim.road.builder import points_in_convex_polygon

    lo, hi = poly.min(axis=0), poly.max(axis=0)
    for _ in range(1000):
        p = rng.uniform(lo, hi)
        if points_in_convex_polygon(p[None], poly)[0]:
            return p
    raise ValueError(f"could not sample inside polygon {poly.tolist()}")


def sample_region_point(net, regions, region: str, rng: np.random.Generator) -> np.ndarray:
    """A world point inside ``region`` ('bus_stop', 'crosswalk' or 'sidewalk') of the town."""
    from agents.recognition.regions import Region

    if region == "bus_stop":
        stops = list(net.bus_stops.values())
        return _sample_in_polygon(np.asarray(stops[int(rng.integers(len(stops)))].platform, float), rng)
    if region == "crosswalk":
        cws = list(net.crosswalks.values())
        return _sample_in_polygon(np.asarray(cws[int(rng.integers(len(cws)))].polygon, float), rng)
    if region == "sidewalk":
        roads = list(net.roads.values())
        for _ in range(1000):
            r = roads[int(rng.integers(len(roads)))]
            s = rng.uniform(0.0, r.reference.length)
            side = 1 if rng.random() < 0.5 else -1
            edge = r.half_width_left if side > 0 else r.half_width_right
            d = side * (edge + rng.uniform(0.2, r.sidewalk_width - 0.2))
            p = r.reference.to_world(s, d)
            if int(regions.label(p)) == Region.SIDEWALK:
                return p
        raise ValueError("could not sample a sidewalk point")
    raise ValueError(f"unknown staging region {region!r}; valid: bus_stop, crosswalk, sidewalk")


def action_only_intention(action: np.ndarray) -> np.ndarray:
    """The context-free reading of a gesture: hail -> pickup, palm-out wave or crossing -> yield, else none."""
    from agents.recognition.intent import Intention
    from unicve_sim.behaviours.motions import Behaviour

    b = np.asarray(action).argmax(axis=1)
    out = np.full(len(b), int(Intention.NONE))
    out[b == Behaviour.WAVE_HAIL] = Intention.PICKUP_REQUEST
    out[np.isin(b, [Behaviour.WAVE_YIELD, Behaviour.CROSS_WALK, Behaviour.RUN_CROSS])] = Intention.YIELD_REQUEST
    return out


def intention_experiment(out_dir: str | Path, checkpoint: str | Path | None = None, json_path: str | Path | None = None,
                         samples: int = 400, data_seed: int = 77, seed: int = 0, subjects: int = 20) -> dict[str, Any]:
    """Intention accuracy of ``PedestrianIntent`` on staged scenes (see the module docstring)."""
    from agents.recognition.data import load_dataset
    from agents.recognition.evaluate import confusion_matrix
    from agents.recognition.intent import INTENTION_NAMES, Intention, PedestrianIntent, combine

    out = Path(out_dir)
    data_dir = ensure_dataset(out / f"staged_{samples}_s{data_seed}", samples, data_seed, subjects)
    arrays, meta = load_dataset(data_dir)
    classes = list(meta["classes"])
    pi = PedestrianIntent(checkpoint=checkpoint)
    rng = np.random.default_rng(seed)
    action = pi.action_probabilities(arrays["joints3d"], arrays["views2d"], arrays["visible"])
    labels = arrays["label"]
    rows, cases, true_xy, truth = [], [], [], []
    for ci, (case, region, acts, intent) in enumerate(STAGED_CASES):
        for i in np.flatnonzero(np.isin(labels, [classes.index(a) for a in acts])):
            rows.append(i)
            cases.append(ci)
            true_xy.append(sample_region_point(pi.regions.net, pi.regions, region, rng))
            truth.append(int(Intention[intent.upper()]))
    rows, cases, truth = np.array(rows), np.array(cases), np.array(truth)
    detected = np.array(true_xy) + rng.normal(0.0, pi.config.position_sigma, size=(len(rows), 2))
    est = pi.infer_actions(action[rows], detected)
    pred = est.most_likely
    onehot = np.eye(len(classes))[labels[rows]]
    oracle = combine(onehot, pi.region_probabilities(detected), pi.table).most_likely
    baseline = action_only_intention(action[rows])
    per_case = {}
    for ci, (case, region, acts, intent) in enumerate(STAGED_CASES):
        sel = cases == ci
        per_case[case] = {"region": region, "actions": list(acts), "true_intention": intent, "scenes": int(sel.sum()),
                          "accuracy": float((pred[sel] == truth[sel]).mean()),
                          "action_only_accuracy": float((baseline[sel] == truth[sel]).mean()),
                          "mean_p_true": float(est.intention[sel, truth[sel]].mean())}
    # the same wave sequence at both places: right only if read as pickup at the stop and yield on the crosswalk
    waves = {}
    for k, i in enumerate(rows):
        if cases[k] in (0, 1):
            waves.setdefault(int(i), {})[int(cases[k])] = bool(pred[k] == truth[k])
    both = [v[0] and v[1] for v in waves.values() if len(v) == 2]
    # example of the paper's worked numbers: one wave at the stop, the same on the crosswalk
    k_stop = next(k for k in range(len(rows)) if cases[k] == 0)
    k_cw = next(k for k in range(len(rows)) if cases[k] == 1 and rows[k] == rows[k_stop])
    x1 = (arrays["joints3d"][rows[k_stop]], arrays["views2d"][rows[k_stop]], arrays["visible"][rows[k_stop]])
    xb = (arrays["joints3d"][rows[:8]], arrays["views2d"][rows[:8]], arrays["visible"][rows[:8]])
    t1 = pi.timing(*x1, detected[k_stop:k_stop + 1])
    t8 = pi.timing(*xb, detected[:8]) / 8
    t1_wall = pi.timing(*x1, detected[k_stop:k_stop + 1], clock="wall")
    result = {
        "staging": (f"generator sequences (new subjects, dataset seed {data_seed}) given positions sampled uniformly "
                    f"in each region of the town map, detected with {pi.config.position_sigma:.2f} m Gaussian noise; "
                    "the generator cannot place its subject in the town"),
        "data": str(data_dir), "checkpoint": str(checkpoint or "assets/recognition/hgnn_mstf.pt"),
        "scenes": len(rows), "accuracy": float((pred == truth).mean()),
        "action_only_accuracy": float((baseline == truth).mean()),
        "true_action_accuracy": float((oracle == truth).mean()),
        "same_wave_context_accuracy": float(np.mean(both)) if both else float("nan"),
        "same_wave_sequences": len(both),
        "recognised_action_accuracy": float((action[rows].argmax(1) == labels[rows]).mean()),
        "per_case": per_case, "intentions": list(INTENTION_NAMES),
        "confusion": confusion_matrix(truth, pred, len(Intention)).tolist(),
        "example": {"at_bus_stop": est.describe(k_stop), "on_crosswalk": est.describe(k_cw)},
        "cpu_seconds_per_pedestrian": t1, "cpu_seconds_per_pedestrian_batch8": t8,
        "wall_seconds_per_pedestrian": t1_wall,
    }
    if json_path is not None:
        atomic_write_json(json_path, result)
    return result


def intention_markdown(r: dict[str, Any]) -> list[str]:
    lines = ["## Context-dependent intention (staged scenes)", "",
             f"Staging: {r['staging']}. Checkpoint: `{r['checkpoint']}`. {r['scenes']} scenes.", "",
             (f"- intention accuracy: **{100 * r['accuracy']:.1f} %** (recognised action x map region); with the true "
             f"action: {100 * r['true_action_accuracy']:.1f} %; reading the gesture alone (hail -> pickup, palm-out "
             f"wave or crossing -> yield): {100 * r['action_only_accuracy']:.1f} %"),
             (f"- the same wave sequence staged at the bus stop and on a crosswalk, read right in both places: "
             f"{100 * r['same_wave_context_accuracy']:.1f} % of {r['same_wave_sequences']} sequences"),
             f"- recognised action accuracy on these sequences: {100 * r['recognised_action_accuracy']:.1f} %",
             (f"- CPU time per pedestrian (inputs + recogniser + regions + combination; thread CPU time, one "
              f"thread): {1e3 * r['cpu_seconds_per_pedestrian']:.2f} ms alone, "
              f"{1e3 * r['cpu_seconds_per_pedestrian_batch8']:.2f} ms in a batch of 8 (wall clock on the shared "
              f"machine while measuring: {1e3 * r['wall_seconds_per_pedestrian']:.2f} ms)"), "",
             "| case | region | true intention | scenes | accuracy (%) | gesture-only accuracy (%) | mean P(true) |",
             "|---|---|---|---|---|---|---|"]
    for case, c in r["per_case"].items():
        lines.append(f"| {case} | {c['region']} | {c['true_intention']} | {c['scenes']} | {100 * c['accuracy']:.1f} | "
                     f"{100 * c['action_only_accuracy']:.1f} | {c['mean_p_true']:.2f} |")
    ex = r["example"]
    lines += ["", "Example, one wave sequence in the two places (cf. the paper's worked numbers):", ""]
    for where, e in ex.items():
        lines.append(f"- {where.replace('_', ' ')}: mu(b={e['action']}) = {e['action_p']:.2f}, mu(pos in "
                     f"{e['region']}) = {e['region_p']:.2f}, joint {e['joint_p']:.2f} -> {e['intention']} "
                     f"({e['intention_p']:.2f})")
    return lines + [""]


# ------------------------------------------------------------------------------------ shipped checkpoint
#: the shipped checkpoint: HGNN-MSTF trained on every sequence of a dataset four times the table's
#: (generator seed 0, 6400 sequences, the table's 40 subjects; the size curve's 3,200 point uses the same
#: file), the whole 25-epoch schedule at lr 0.05 (the paper's; the table's validation chose 0.05 on one
#: split and 0.1 on the other), evaluated on a fresh dataset (generator seed 101: new subjects).
SHIP = {"samples": 6400, "data_seed": 0, "subjects": 40, "eval_samples": 800, "eval_seed": 101, "model": "hgnn_mstf",
        "epochs": 25, "seed": 0, "width": 16, "lr": 0.05, "batch_size": 32}


def ship_checkpoint(out_dir: str | Path = "out/recognition/ship", progress: bool = True,
                    asset: str | Path | None = None, docs_dir: str | Path = "docs/recognition") -> dict[str, Any]:
    """Train HGNN-MSTF on every sequence of its own dataset, evaluate it on a fresh one, copy it to assets/
    (its confusion matrix on the fresh data: ``docs_dir/confusion/shipped_fresh_data.png``)."""
    from agents.recognition.data import load_dataset, tensor_set
    from agents.recognition.evaluate import evaluate_checkpoint
    from agents.recognition.intent import default_checkpoint
    from agents.recognition.models import ModelConfig
    from agents.recognition.train import FINAL, TrainConfig, train

    out = Path(out_dir)
    data = ensure_dataset(out.parent / f"data_{SHIP['samples']}_s{SHIP['data_seed']}", SHIP["samples"],
                          SHIP["data_seed"], SHIP["subjects"])  # shared with the results table
    icfg = InputConfig()
    arrays, meta = load_dataset(data)
    tr = tensor_set(arrays, np.arange(len(arrays["label"])), icfg)
    mcfg = ModelConfig(name=SHIP["model"], in_channels=icfg.in_channels, num_views=icfg.num_views,
                       num_frames=int(arrays["joints3d"].shape[1]), num_classes=len(meta["classes"]), width=SHIP["width"])
    tcfg = TrainConfig(epochs=SHIP["epochs"], batch_size=SHIP["batch_size"], lr=SHIP["lr"], seed=SHIP["seed"])
    command = "unicve-sim recognise ship  (agents.recognition.experiments.ship_checkpoint)"
    train(tr, None, mcfg, tcfg, out / "run", icfg, list(meta["classes"]), progress=progress,
          meta={"data": str(data), "dataset_seed": SHIP["data_seed"], "dataset_samples": SHIP["samples"],
                "reproduce": command, "ship": SHIP})
    fresh = ensure_dataset(out / f"eval_{SHIP['eval_samples']}_s{SHIP['eval_seed']}", SHIP["eval_samples"],
                           SHIP["eval_seed"], SHIP["subjects"])
    target = Path(asset) if asset is not None else default_checkpoint()
    target.parent.mkdir(parents=True, exist_ok=True)
    from unicve_sim.io import atomic_path

    with atomic_path(target) as tmp:
        shutil.copyfile(out / "run" / FINAL, tmp)
    ev = evaluate_checkpoint(target, fresh, target.with_name("hgnn_mstf_eval.json"),
                             Path(docs_dir) / "confusion" / "shipped_fresh_data.png")
    summary = {"checkpoint": str(target), "bytes": target.stat().st_size, "reproduce": command, **SHIP,
               "fresh_data_accuracy": ev["accuracy"], "parameters": ev["parameters"],
               "cpu_ms_per_sequence": 1e3 * ev["cpu_seconds_per_sequence"]}
    atomic_write_json(target.with_name("hgnn_mstf.json"), summary)
    return summary

