"""File I/O: atomic writes (nothing on disk is ever half-written) and reads that name a bad file."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Iterator


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` only if the block succeeds."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=suffix or target.suffix, dir=target.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.chmod(tmp_path, 0o644)  # mkstemp makes owner-only files; results are meant to be shared
        os.replace(tmp_path, target)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary directory beside ``path``; when the block succeeds, fsync what it wrote and rename
    it onto ``path`` (which must not exist): the directory is complete or absent, even after a power cut."""
    target = Path(path)
    if target.exists():
        raise ValueError(f"{target} already exists (atomic_dir never writes into an existing directory)")
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent))
    try:
        yield tmp
        os.chmod(tmp, 0o755)  # mkdtemp makes an owner-only directory; results are meant to be shared
        for f in (q for q in tmp.rglob("*") if q.is_file()):
            _fsync(f, os.O_RDONLY)
        for d in [*(q for q in tmp.rglob("*") if q.is_dir()), tmp]:
            _fsync(d, os.O_RDONLY | os.O_DIRECTORY)
        os.rename(tmp, target)
        _fsync(target.parent, os.O_RDONLY | os.O_DIRECTORY)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def _fsync(path: Path, flags: int) -> None:
    fd = os.open(path, flags)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike, obj: Any) -> Path:
    return atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True, default=_json_default) + "\n")


def _json_default(o: Any) -> Any:
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def read_json(path: str | os.PathLike, what: str = "JSON file") -> Any:
    """``json.loads`` of the file, or a ValueError naming it and what is wrong (missing, unreadable,
    truncated or not JSON) instead of a bare OSError or JSONDecodeError."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise ValueError(f"cannot read {what} {p}: {e.strerror or e}") from None
    except UnicodeDecodeError:
        raise ValueError(f"{what} {p} is not text (corrupt or another kind of file)") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"{what} {p} is not valid JSON (truncated or corrupt?): {e}") from None


def read_torch(path: str | os.PathLike, what: str = "checkpoint") -> Any:
    """``torch.load(path, weights_only=True)`` onto the CPU, or one line naming the file when it is missing,
    truncated, corrupt or not a file of tensors and plain containers (never a retry without weights_only).
    torch.save records a CRC-32 of every record in its zip archive but torch.load never checks them, so a
    flipped bit inside a tensor would load silently: :func:`check_zip_crcs` checks them first."""
    import torch

    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{what} {p} does not exist")
    check_zip_crcs(p, what)
    try:
        return torch.load(p, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - zip, pickle and weights-only refusals alike
        first = str(e).strip().splitlines()[0] if str(e).strip() else ""
        raise ValueError(f"cannot read {what} {p}: truncated, corrupt or not a torch file of tensors "
                         f"({type(e).__name__}: {first[:120]})") from None


def check_zip_crcs(path: str | os.PathLike, what: str = "file") -> None:
    """Read every record of a zip archive (a torch file) against the CRC-32 stored for it; a ValueError naming
    the file and the damaged record on a mismatch. Not a zip archive (truncated, or another format): nothing
    to check here, the reader that follows says what is wrong. A record stored with a CRC of 0 (torch's
    ``compute_crc32`` off) carries no checksum and is skipped."""
    import zipfile

    p = Path(path)
    if not zipfile.is_zipfile(p):
        return
    name = "?"
    try:
        with zipfile.ZipFile(p) as z:
            for info in z.infolist():
                name = info.filename
                if info.CRC == 0:
                    continue
                with z.open(info) as f:
                    while f.read(1 << 22):
                        pass
    except Exception as e:  # noqa: BLE001 - BadZipFile (bad CRC, damaged header), EOFError, OSError alike
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ValueError(f"{what} {p} is corrupt: record {name!r} does not match its checksum or header "
                         f"({first[:120]})") from None
