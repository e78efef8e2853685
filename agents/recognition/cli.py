"""``unicve-sim recognise train|eval|experiments|ship|intent``: the pedestrian recogniser's commands."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

from agents.recognition.models import MODEL_NAMES


def _train(a: argparse.Namespace) -> int:
    import numpy as np

    from agents.recognition.data import InputConfig, load_dataset, split_rows, tensor_set
    from agents.recognition.models import ModelConfig
    from agents.recognition.train import TrainConfig, train

    icfg = InputConfig(stream=a.stream)
    arrays, meta = load_dataset(a.data)
    if a.protocol == "all":
        train_rows, test_rows = np.arange(len(arrays["label"])), np.zeros(0, np.int64)
    else:
        train_rows, test_rows = split_rows(arrays, meta, a.protocol)
    tr = tensor_set(arrays, train_rows, icfg)
    te = tensor_set(arrays, test_rows, icfg) if len(test_rows) else None
    mcfg = ModelConfig(name=a.model, in_channels=icfg.in_channels, num_views=icfg.num_views,
                       num_frames=int(arrays["joints3d"].shape[1]), num_classes=len(meta["classes"]), width=a.width)
    tcfg = TrainConfig(epochs=a.epochs, batch_size=a.batch_size, lr=a.lr, seed=a.seed, threads=a.threads)
    res = train(tr, te, mcfg, tcfg, a.out, icfg, list(meta["classes"]), resume=not a.no_resume,
                progress=not a.no_progress,
                meta={"data": str(a.data), "protocol": a.protocol, "dataset_seed": meta["config"]["seed"],
                      "dataset_samples": len(arrays["label"])})
    print(json.dumps({"out": str(a.out), "model": a.model, "protocol": a.protocol, "seed": a.seed,
                      "test_accuracy": res.test_accuracy, "final_train_acc": res.history[-1]["train_acc"]}, indent=2))
    return 0


def _eval(a: argparse.Namespace) -> int:
    from agents.recognition.evaluate import evaluate_checkpoint
    from agents.recognition.intent import default_checkpoint

    out = evaluate_checkpoint(a.checkpoint or default_checkpoint(), a.data, a.json, a.plot)
    brief = {k: out[k] for k in ("model", "samples", "accuracy", "parameters", "cpu_seconds_per_sequence")}
    brief["splits"] = {k: v["accuracy"] for k, v in out["splits"].items()}
    print(json.dumps(brief, indent=2))
    return 0


def _experiments(a: argparse.Namespace) -> int:
    import dataclasses

    from agents.recognition.experiments import ExperimentConfig, run_experiments

    cfg = ExperimentConfig.quick() if a.quick else ExperimentConfig()
    if a.models is not None:  # the size curve and the view ablations default to the models compared
        if a.size_models is None:
            a.size_models = [m for m in cfg.size_models if m in a.models]
        if a.view_ablations is None and "hgnn_mstf" not in a.models:
            a.view_ablations = []
    overrides = {k: (tuple(v) if isinstance(v, list) else v) for k, v in
                 (("models", a.models), ("protocols", a.protocols), ("seeds", a.seeds), ("widths", a.widths),
                  ("lrs", a.lrs), ("max_epochs", a.max_epochs), ("patience", a.patience), ("sizes", a.sizes),
                  ("size_models", a.size_models), ("view_ablations", a.view_ablations)) if v is not None}
    run_experiments(dataclasses.replace(cfg, **overrides), out_dir=a.out, docs_dir=a.docs, jobs=a.jobs,
                    progress=not a.no_progress)
    return 0


def _ship(a: argparse.Namespace) -> int:
    from agents.recognition.experiments import ship_checkpoint

    print(json.dumps(ship_checkpoint(out_dir=a.out, progress=not a.no_progress, docs_dir=a.docs), indent=2))
    return 0


def _intent(a: argparse.Namespace) -> int:
    from agents.recognition.experiments import intention_experiment

    res = intention_experiment(a.out, checkpoint=a.checkpoint, json_path=a.json)
    print(json.dumps({k: res[k] for k in ("accuracy", "action_only_accuracy", "same_wave_context_accuracy",
                                          "cpu_seconds_per_pedestrian")}, indent=2))
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="unicve-sim recognise", description="pedestrian behaviour recognition (HGNN-MSTF)")
    sub = p.add_subparsers(dest="cmd", required=True)

    t = sub.add_parser("train", help="train one recogniser on a generated skeleton dataset")
    t.add_argument("--data", required=True, metavar="DIR", help="directory the skeleton generator wrote")
    t.add_argument("--model", default="hgnn_mstf", choices=MODEL_NAMES,
                   help=f"which recogniser: {', '.join(MODEL_NAMES)} (default: %(default)s)")
    t.add_argument("--protocol", default="cross_subject", choices=("cross_subject", "cross_view", "all"),
                   help="split to train on ('all': every sequence, no test; default: %(default)s)")
    t.add_argument("--out", required=True, metavar="DIR",
                   help="run directory (checkpoint, log.csv, model.pt); resumes if present")
    t.add_argument("--epochs", type=int, default=12, help="training epochs (default: %(default)s)")
    t.add_argument("--batch-size", type=int, default=32, help="sequences per batch (default: %(default)s)")
    t.add_argument("--lr", type=float, default=0.05, help="SGD learning rate (default: %(default)s)")
    t.add_argument("--width", type=int, default=16, help="the model's base channel width (default: %(default)s)")
    t.add_argument("--stream", default="joint_bone", choices=("joint", "bone", "joint_bone"),
                   help="input stream: joint positions, bone vectors or both (default: %(default)s)")
    t.add_argument("--seed", type=int, default=0, help="seed of the initialisation and batches (default: %(default)s)")
    t.add_argument("--threads", type=int, default=1, help="torch CPU threads (default: %(default)s)")
    t.add_argument("--no-resume", action="store_true",
                   help="start afresh even if OUT holds a checkpoint (default: resume)")
    t.add_argument("--no-progress", action="store_true", help="no progress bar (default: shown)")
    t.set_defaults(func=_train)

    e = sub.add_parser("eval", help="evaluate a checkpoint (default: the shipped one) on a generated dataset")
    e.add_argument("--data", required=True, metavar="DIR", help="directory the skeleton generator wrote")
    e.add_argument("--json", default=None, metavar="PATH",
                   help="write the full result (accuracy, confusion matrix) here (default: print a summary only)")
    e.add_argument("--checkpoint", default=None, metavar="PATH",
                   help="the checkpoint to evaluate (default: the shipped assets/recognition/hgnn_mstf.pt)")
    e.add_argument("--plot", default=None, metavar="PATH",
                   help="write the confusion matrix plot (PNG) here (default: none)")
    e.set_defaults(func=_eval)

    x = sub.add_parser("experiments", help="the results table: validation-tuned, early-stopped, 3 seeds x 2 splits x all models")
    x.add_argument("--out", default="out/recognition", metavar="DIR",
                   help="datasets and run directories (default: %(default)s)")
    x.add_argument("--docs", default="docs/recognition", metavar="DIR",
                   help="results.json, results.md and plots (default: %(default)s)")
    x.add_argument("--jobs", type=int, default=1, help="runs in parallel, one thread each (default: %(default)s)")
    x.add_argument("--models", nargs="+", choices=MODEL_NAMES, default=None,
                   help="models to compare (default: all)")
    x.add_argument("--protocols", nargs="+", choices=("cross_subject", "cross_view"), default=None,
                   help="splits (default: both)")
    x.add_argument("--seeds", nargs="+", type=int, default=None, help="training seeds (default: 0 1 2)")
    x.add_argument("--widths", nargs="+", type=int, default=None, help="width grid (default: 16 32)")
    x.add_argument("--lrs", nargs="+", type=float, default=None, help="learning-rate grid (default: 0.05 0.1)")
    x.add_argument("--max-epochs", type=int, default=None, help="epochs at most per run (default: 60)")
    x.add_argument("--patience", type=int, default=None,
                   help="early stop after this many epochs without a better validation accuracy (default: 10)")
    x.add_argument("--sizes", type=int, nargs="*", default=None,
                   help="training-set sizes of the size curve, none to skip it (default: 800 3200 12800)")
    x.add_argument("--size-models", nargs="+", default=None, choices=MODEL_NAMES,
                   help="models of the size curve (default: hgnn_mstf stgcn mlp)")
    x.add_argument("--view-ablations", nargs="*", default=None, choices=("cameras_only", "skeleton_3d_only"),
                   help="HGNN-MSTF trained on fewer views, none to skip (default: cameras_only skeleton_3d_only)")
    x.add_argument("--quick", action="store_true",
                   help="tiny sizes, to check the pipeline end to end (default: the full sizes)")
    x.add_argument("--no-progress", action="store_true", help="no progress bar (default: shown)")
    x.set_defaults(func=_experiments)

    s = sub.add_parser("ship", help="reproduce the shipped checkpoint assets/recognition/hgnn_mstf.pt")
    s.add_argument("--out", default="out/recognition/ship", metavar="DIR",
                   help="dataset and run directory (default: %(default)s)")
    s.add_argument("--docs", default="docs/recognition", metavar="DIR",
                   help="where the confusion plot on fresh data goes, DIR/confusion/shipped_fresh_data.png "
                        "(default: %(default)s)")
    s.add_argument("--no-progress", action="store_true", help="no progress bar (default: shown)")
    s.set_defaults(func=_ship)

    i = sub.add_parser("intent", help="intention accuracy on staged scenes (same wave at a bus stop / crosswalk)")
    i.add_argument("--out", default="out/recognition/intent", metavar="DIR",
                   help="where the staged scenes are written (default: %(default)s)")
    i.add_argument("--checkpoint", default=None, metavar="PATH",
                   help="the recogniser's checkpoint (default: the shipped one)")
    i.add_argument("--json", default=None, metavar="PATH", help="write the full result here (default: print a summary)")
    i.set_defaults(func=_intent)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
