"""Dataset directories: a memmap TensorDict of transitions, the map token table and a manifest.

Layout of DIR::

    manifest.json      counts, seeds, task, driver, noise, code version, per-file size and sha256
    transitions/       TensorDict.memmap of every transition (batch = transitions)
    map/               TensorDict.memmap of the static token table (points, kind, signal)

Written into a temporary sibling directory and renamed at the end, so DIR is complete or absent.
``TensorDict.load_memmap(DIR / "transitions")`` loads it in torchrl directly; ``load_dataset`` first
checks every file against the manifest so a truncated or corrupted shard is an error naming it.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import torch
from tensordict import TensorDict

MANIFEST = "manifest.json"
FORMAT_VERSION = 1


class DatasetError(ValueError):
    """A dataset directory is missing, incomplete, or does not match its manifest."""


@dataclass(frozen=True)
class Dataset:
    """Loaded transitions (batch = transitions), the map token table and the manifests it came from.

    Several directories load into one: their token tables are concatenated and ``map_index`` offset,
    ``dataset`` says which directory a transition came from."""

    transitions: TensorDict
    map: TensorDict
    manifests: tuple[dict, ...]


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _files(root: Path) -> list[Path]:
    return sorted(p for p in root.rglob("*") if p.is_file() and p.name != MANIFEST)


def write_dataset(out: str | os.PathLike, transitions: TensorDict, map_table: TensorDict, manifest: dict,
                  overwrite: bool = False) -> Path:
    """Write the dataset atomically: a temporary directory beside ``out``, renamed onto it when complete."""
    out = Path(out)
    if out.exists() and not overwrite:
        raise DatasetError(f"{out} exists; pass overwrite=True (--overwrite) to replace it")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        transitions.memmap(tmp / "transitions")
        map_table.memmap(tmp / "map")
        files = {str(p.relative_to(tmp)): {"bytes": p.stat().st_size, "sha256": _sha256(p)} for p in _files(tmp)}
        full = {"format_version": FORMAT_VERSION, **manifest, "files": files}
        (tmp / MANIFEST).write_text(json.dumps(full, indent=2, sort_keys=True) + "\n")
        for p in [tmp, *tmp.rglob("*")]:
            os.chmod(p, 0o755 if p.is_dir() else 0o644)
        if out.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old.", dir=out.parent))
            os.replace(out, old / "d")
            os.replace(tmp, out)
            shutil.rmtree(old)
        else:
            os.replace(tmp, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return out


def read_manifest(path: str | os.PathLike) -> dict:
    root = Path(path)
    mf = root / MANIFEST
    if not mf.is_file():
        raise DatasetError(f"{root} is not a dataset directory: {mf} is missing")
    try:
        return json.loads(mf.read_text())
    except json.JSONDecodeError as e:
        raise DatasetError(f"{mf} is not valid JSON: {e}") from None


def verify(path: str | os.PathLike) -> dict:
    """Check every file named by the manifest (present, size, sha256); return the manifest."""
    root = Path(path)
    manifest = read_manifest(root)
    if manifest.get("format_version") != FORMAT_VERSION:
        raise DatasetError(f"{root / MANIFEST}: format_version {manifest.get('format_version')!r}, "
                           f"this code reads {FORMAT_VERSION}")
    for rel, info in manifest["files"].items():
        p = root / rel
        if not p.is_file():
            raise DatasetError(f"dataset file {p} is missing")
        size = p.stat().st_size
        if size != info["bytes"]:
            raise DatasetError(f"dataset file {p} is truncated or grown: {size} bytes, manifest says {info['bytes']}")
        if _sha256(p) != info["sha256"]:
            raise DatasetError(f"dataset file {p} is corrupt: its sha256 does not match the manifest")
    return manifest


def _load_one(path: Path) -> tuple[TensorDict, TensorDict, dict]:
    manifest = verify(path)
    try:
        tr = TensorDict.load_memmap(path / "transitions")
        mp = TensorDict.load_memmap(path / "map")
    except Exception as e:  # a file edited consistently with a forged manifest still fails here
        raise DatasetError(f"{path}: cannot load the memmap TensorDicts: {e}") from None
    if tr.batch_size[0] != manifest["transitions"]:
        raise DatasetError(f"{path}: {tr.batch_size[0]} transitions on disk, manifest says {manifest['transitions']}")
    return tr, mp, manifest


def load_dataset(paths: str | os.PathLike | Sequence[str | os.PathLike], in_memory: bool = True) -> Dataset:
    """Verify and load one dataset directory or several (concatenated, map indices offset)."""
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    paths = [Path(p) for p in paths]
    if not paths:
        raise DatasetError("no dataset directories given")
    loaded = [_load_one(p) for p in paths]
    if len(loaded) == 1 and not in_memory:
        tr, mp, m = loaded[0]
        return Dataset(tr, mp, (m,))
    groups = {tuple(m["signal_groups"]) for _, _, m in loaded}
    if len(groups) > 1:
        raise DatasetError(f"datasets disagree on the town's signal groups: {sorted(groups)}")
    keys = [set(tr.keys(include_nested=True, leaves_only=True)) - {"dataset"} for tr, _, _ in loaded]  # set below
    for p, k in zip(paths[1:], keys[1:]):
        if k != keys[0]:
            raise DatasetError(f"{p} records other columns than {paths[0]}: only in {p}: "
                               f"{sorted(map(str, k - keys[0]))}, only in {paths[0]}: {sorted(map(str, keys[0] - k))} "
                               f"(record them with the same sensors and intention)")
    trs, mps, offset = [], [], 0
    for i, (tr, mp, _) in enumerate(loaded):
        tr = tr.to_tensordict() if hasattr(tr, "to_tensordict") else tr.clone()
        tr["map_index"] = tr["map_index"] + offset
        tr["dataset"] = torch.full((tr.batch_size[0],), i, dtype=torch.int64)
        offset += mp.batch_size[0]
        trs.append(tr)
        mps.append(mp.to_tensordict() if hasattr(mp, "to_tensordict") else mp.clone())
    return Dataset(torch.cat(trs), torch.cat(mps), tuple(m for _, _, m in loaded))
