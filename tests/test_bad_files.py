"""Bad files: truncated, corrupt, empty or foreign files each give one clear error naming the file; no
loader unpickles code (``torch.load(..., weights_only=True)``, ``np.load(..., allow_pickle=False)``);
writes are atomic; a CLI run writes only the paths it was given."""

from __future__ import annotations

import json
import re
import shutil
import struct
import zipfile
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SOURCES = [p for d in ("unicve_sim", "agents", "tasks", "bench") for p in (ROOT / d).rglob("*.py")]


def _damaged(src: Path, tmp: Path) -> dict[str, Path]:
    """Copies of ``src`` truncated to half, with flipped bytes in the middle, empty, a text file, and (a torch
    zip) one bit flipped in the middle of its largest tensor, where only a checksum can see it."""
    data = src.read_bytes()
    out = {}
    mid = len(data) // 2
    cases = [("truncated", data[:mid]), ("empty", b""), ("text", b"not a checkpoint\n"),
             ("flipped", data[:mid] + bytes(b ^ 0xFF for b in data[mid:][:4096]) + data[mid + 4096:])]
    if zipfile.is_zipfile(src):
        at = _middle_of_largest_record(src)
        cases.append(("bit", data[:at] + bytes([data[at] ^ 0x10]) + data[at + 1:]))
    for kind, blob in cases:
        p = tmp / f"{kind}{src.suffix}"
        p.write_bytes(blob)
        out[kind] = p
    return out


def _middle_of_largest_record(path: Path) -> int:
    """Offset in the file of the middle byte of the zip archive's largest record (a tensor's data)."""
    with zipfile.ZipFile(path) as z:
        info = max(z.infolist(), key=lambda i: i.file_size)
    with open(path, "rb") as f:
        f.seek(info.header_offset)
        header = f.read(30)
    name_len, extra_len = struct.unpack("<HH", header[26:30])
    assert info.compress_type == zipfile.ZIP_STORED and info.file_size > 0
    return info.header_offset + 30 + name_len + extra_len + info.file_size // 2


def _clear(fn, path: Path) -> str:
    """``fn(path)`` must raise one ValueError naming the file."""
    with pytest.raises(ValueError) as e:
        fn(path)
    msg = str(e.value)
    assert str(path) in msg or path.name in msg, msg
    assert "\n" not in msg.strip(), msg  # one line, no dump of the pickle machinery
    return msg


def test_damaged_checkpoints_name_the_file(tmp_path):
    from agents.drivers import make_driver
    from agents.scripts.utils import load_checkpoint, load_policy
    from agents.world_model.train import load_checkpoint as load_world_model

    cases = [(ROOT / "assets/policies/bc_unprotected_left_turn.pt", load_policy),
             (ROOT / "assets/policies/bc_unprotected_left_turn.pt", load_checkpoint),
             (ROOT / "assets/policies/bc_unprotected_left_turn.pt", lambda p: make_driver(f"policy:{p}")),
             (ROOT / "assets/world_model/jtpwm.pt", load_world_model)]
    for src, load in cases:
        damaged = _damaged(src, tmp_path)
        assert set(damaged) == {"truncated", "empty", "text", "flipped", "bit"}
        for kind, bad in damaged.items():
            msg = _clear(load, bad)
            if kind in ("flipped", "bit"):  # inside a tensor's data: caught by the zip's CRC-32 alone
                assert "does not match its checksum" in msg, msg
    _clear(load_policy, tmp_path / "missing.pt")
    import torch

    # without the CRC check, torch itself loads the one-bit flip (a wrong weight, silently)
    bit = _damaged(ROOT / "assets/policies/bc_unprotected_left_turn.pt", tmp_path)["bit"]
    assert torch.load(bit, map_location="cpu", weights_only=True)["kind"] == "unicve-sim policy"
    # a well-formed file of the wrong kind: named, with the kind it holds
    wm = tmp_path / "wm_as_policy.pt"
    shutil.copy(ROOT / "assets/world_model/jtpwm.pt", wm)
    assert "not a unicve-sim policy" in _clear(load_policy, wm)


def test_every_torch_file_carries_a_checksum_for_each_record(tmp_path):
    """The CRC check needs torch.save's CRC-32s (``compute_crc32``, on by default): the shipped files and a
    freshly written checkpoint carry one for every non-empty record."""
    import torch

    from agents.scripts.utils import save_checkpoint

    save_checkpoint(tmp_path / "ck.pt", {"w": torch.arange(1000.0), "kind": "x"})
    for f in [*sorted((ROOT / "assets").rglob("*.pt")), tmp_path / "ck.pt"]:
        with zipfile.ZipFile(f) as z:
            unchecked = [i.filename for i in z.infolist() if i.file_size and i.CRC == 0]
        assert unchecked == [], (f, unchecked)


def test_damaged_recogniser_checkpoint_names_the_file(tmp_path):
    from agents.recognition.train import load_bundle

    for kind, bad in _damaged(ROOT / "assets/recognition/hgnn_mstf.pt", tmp_path).items():
        msg = _clear(load_bundle, bad)
        if kind in ("flipped", "bit"):
            assert "does not match its checksum" in msg, msg


def test_damaged_episode_and_profile_json_name_the_file(tmp_path):
    from unicve_sim.metrics.episode import EpisodeRecord
    from unicve_sim.metrics.profiles import ProfileRecorder
    from unicve_sim.render.plots import load_episode

    good = json.dumps({"result": {}, "episodes": []})
    for name, blob in (("truncated.json", good[: len(good) // 2].encode()), ("empty.json", b""),
                       ("binary.json", bytes(range(256)))):
        p = tmp_path / name
        p.write_bytes(blob)
        for load in (load_episode, EpisodeRecord.load_json, ProfileRecorder.from_json):
            _clear(load, p)
    for load in (load_episode, EpisodeRecord.load_json, ProfileRecorder.from_json):
        _clear(load, tmp_path / "missing.json")
    lst = tmp_path / "list.json"
    lst.write_text("[1, 2]")
    _clear(load_episode, lst)


def test_damaged_skeleton_npz_names_the_file(tmp_path):
    from unicve_sim.datasets.skeletons import META_NAME, load_skeleton_dataset

    d = tmp_path / "ds"
    d.mkdir()
    np.savez(d / "arrays.npz", x=np.arange(1000.0), y=np.arange(1000))
    (d / META_NAME).write_text(json.dumps({"files": {"arrays": "arrays.npz"}}))
    arrays, _ = load_skeleton_dataset(d)
    assert arrays["x"].shape == (1000,)
    data = (d / "arrays.npz").read_bytes()
    at = _middle_of_largest_record(d / "arrays.npz")  # one bit inside an array: the zip's CRC-32 sees it
    bit = data[:at] + bytes([data[at] ^ 1]) + data[at + 1:]
    for blob in (data[: len(data) // 2], b"", b"PK\x03\x04 not a zip", bit):
        (d / "arrays.npz").write_bytes(blob)
        with pytest.raises(ValueError, match=re.escape(str(d / "arrays.npz"))):
            load_skeleton_dataset(d)
    (d / "arrays.npz").unlink()
    with pytest.raises(ValueError, match="cannot read skeleton arrays .*arrays.npz"):
        load_skeleton_dataset(d)
    (d / META_NAME).write_text('{"files": ')
    with pytest.raises(ValueError, match=re.escape(str(d / META_NAME))):
        load_skeleton_dataset(d)
    (d / META_NAME).unlink()
    with pytest.raises(ValueError, match="cannot read skeleton dataset metadata"):
        load_skeleton_dataset(d)


def test_damaged_dataset_shards_name_the_file(tmp_path):
    import torch
    from tensordict import TensorDict

    from agents.data.store import DatasetError, load_dataset, write_dataset

    tr = TensorDict({"obs": torch.arange(200.0).reshape(50, 4), "action": torch.zeros(50, 3),
                     "map_index": torch.zeros(50, dtype=torch.int64)}, [50])
    mp = TensorDict({"points": torch.zeros(6, 5, 2)}, [6])
    good = write_dataset(tmp_path / "good", tr, mp, {"transitions": 50, "signal_groups": []})
    assert load_dataset(good).transitions.batch_size[0] == 50
    shard = next(p for p in sorted((good / "transitions").rglob("*.memmap")))
    for name, damage in (("truncated", lambda p: p.write_bytes(p.read_bytes()[:-8])),
                         ("flipped", lambda p: p.write_bytes(bytes([p.read_bytes()[0] ^ 0xFF]) + p.read_bytes()[1:])),
                         ("missing", lambda p: p.unlink())):
        d = tmp_path / name
        shutil.copytree(good, d)
        target = d / shard.relative_to(good)
        damage(target)
        with pytest.raises(DatasetError, match=re.escape(str(target))) as e:
            load_dataset(d)
        assert isinstance(e.value, ValueError) and "\n" not in str(e.value)
    d = tmp_path / "manifest"
    shutil.copytree(good, d)
    (d / "manifest.json").write_text((good / "manifest.json").read_text()[:40])
    with pytest.raises(DatasetError, match=re.escape(str(d / "manifest.json"))):
        load_dataset(d)


# -- how files are read and written ------------------------------------------------------------------------
def _calls(pattern: str) -> list[tuple[str, int, str]]:
    """Source lines of the package matching ``pattern`` (call sites, not comments or docstrings)."""
    out = []
    for p in SOURCES:
        for i, line in enumerate(p.read_text().splitlines(), 1):
            code = line.split("#", 1)[0]
            if re.search(pattern, code) and not code.lstrip().startswith(("``", '"', "'")):
                out.append((str(p.relative_to(ROOT)), i, line.strip()))
    return out


def test_every_torch_load_is_weights_only_and_no_pickled_numpy():
    loads = _calls(r"torch\.load\(")
    assert loads, "the grep found no torch.load at all"
    assert [c for c in loads if "weights_only=True" not in c[2]] == []
    assert _calls(r"allow_pickle\s*=\s*True") == []
    assert _calls(r"\bpickle\.loads?\(") == []
    np_loads = _calls(r"\bnp\.load\(")
    assert [c for c in np_loads if "allow_pickle=False" not in c[2]] == []


#: writes that are not through unicve_sim.io's atomic helpers, and why each is still never half-written
NON_HELPER_WRITES = {
    "agents/scripts/utils.py": "save_checkpoint: temporary file, fsync, os.replace",
    "agents/world_model/train.py": "save_checkpoint: torch.save into a temporary path, then os.replace",
    "agents/data/store.py": "a temporary directory renamed onto the dataset when complete",
    "agents/scripts/train.py": "the replay buffer: torchrl's dumps into unicve_sim.io.atomic_dir's directory",
    "bench/soak.py": "the per-episode progress log is appended to (a log); the summary is atomic",
    "bench/bench_recognition.py": "source files of a throwaway package in a temporary directory",
}


def test_writes_go_through_the_atomic_helpers():
    pattern = (r"\.write_text\(|\.write_bytes\(|open\([^)]*['\"][wax]b?\+?['\"]|torch\.save\(|np\.savez?|"
               r"\.savefig\(|imwrite\(|\.memmap\(|\.dumps\(tmp")
    found = [c for c in _calls(pattern) if c[0] != "unicve_sim/io.py"]
    unexplained = []
    for path, line, code in found:
        if path in NON_HELPER_WRITES:
            continue
        if re.search(r"\b(tmp|buf)\b", code):  # into atomic_path's temporary file or an in-memory buffer
            continue
        unexplained.append((path, line, code))
    assert unexplained == []


def test_cli_writes_only_the_paths_it_was_given(tmp_path, monkeypatch):
    """A run, a plot, an HTML replay, the vehicle report and a skeleton dataset in an empty working directory:
    afterwards it holds exactly the named files (no MUJOCO_LOG.TXT, no default out/, no temporary file left
    behind). ``train`` is checked the same way by tests/test_reliability.py's killed run."""
    from unicve_sim import cli

    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    rc = cli.main(["run", "crosswalk_yield", "--driver", "full_throttle", "--max-steps", "5", "--no-progress",
                   "--json", "named/run.json"])
    assert rc == 0
    assert cli.main(["plot", "named/run.json", "--out", "named/plot.png"]) == 0
    assert cli.main(["view", "crosswalk_yield", "--driver", "full_throttle", "--max-steps", "3",
                     "--html", "named/replay.html"]) == 0
    assert cli.main(["vehicle-report", "--json", "named/vehicle.json"]) == 0
    assert cli.main(["skeletons", "generate", "--out", "named/skel", "--samples", "8", "--subjects", "2",
                     "--frames", "10"]) == 0
    files = sorted(str(p.relative_to(work)) for p in work.rglob("*"))
    skel = sorted(f for f in files if f.startswith("named/skel/"))
    assert skel and all(f.endswith((".npz", ".json")) for f in skel), skel
    assert sorted(set(files) - set(skel)) == ["named", "named/plot.png", "named/replay.html", "named/run.json",
                                              "named/skel", "named/vehicle.json"]
