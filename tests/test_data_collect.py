"""Recorded datasets: round trip, byte-identical reruns, corrupt and truncated shards, several dirs."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from agents.data.collect import CollectConfig, collect
from agents.data.scene import MAX_AGENTS
from agents.data.store import DatasetError, load_dataset

CFG = CollectConfig("car_following", episodes=2, seed=3, max_steps=40, action_noise=0.1)


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("data")
    td, mp, manifest = collect(CFG, root / "a", progress=False)
    collect(CFG, root / "b", progress=False)
    return root, td, mp, manifest


def _tree_bytes(d):
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def test_round_trip(written):
    root, td, mp, manifest = written
    ds = load_dataset(root / "a")
    assert ds.transitions.batch_size[0] == 80 == manifest["transitions"]
    for key in td.keys(include_nested=True, leaves_only=True):
        assert torch.equal(ds.transitions[key], td[key]), key
    assert torch.equal(ds.map["points"], mp["points"])
    tr = ds.transitions
    assert tr["agents"].shape == (80, MAX_AGENTS, 8)
    assert bool(tr["agent_present"][:, 0].all())  # the bus is always present
    assert tr["episode_seed"].unique().tolist() == [3, 4]
    assert tr["step"][:40].tolist() == list(range(40))
    assert bool(tr["truncated"][39]) and bool(tr["done"][39]) and not bool(tr["done"][:39].any())
    noise = (tr["action"] - tr["expert_action"]).abs()
    assert float(noise.max()) > 0.0  # the executed action is the noisy one
    assert float(tr["action"][:, 2].abs().max()) <= 1.0 and float(tr["action"][:, :2].min()) >= 0.0
    assert set(manifest["reward_terms"]) == {"r_b", "r_h", "r_t", "r_l"}
    terms = sum(tr["reward", t] for t in manifest["reward_terms"])
    assert torch.allclose(terms, tr["reward", "reward"], atol=1e-4)
    idx = tr["map_index"][tr["map_mask"]]
    assert int(idx.max()) < ds.map.batch_size[0]


def test_same_seed_same_bytes(written):
    root, *_ = written
    a, b = _tree_bytes(root / "a"), _tree_bytes(root / "b")
    assert a.keys() == b.keys()
    assert all(a[k] == b[k] for k in a), [k for k in a if a[k] != b[k]]


def test_other_seed_differs(written, tmp_path):
    root, td, *_ = written
    other, _, _ = collect(CollectConfig("car_following", episodes=1, seed=5, max_steps=40, action_noise=0.1),
                          progress=False)
    assert not torch.equal(other["agents"], td["agents"][:40])


def test_corrupt_and_truncated_shard(written, tmp_path):
    import shutil

    root, *_ = written
    bad = tmp_path / "bad"
    shutil.copytree(root / "a", bad)
    f = bad / "transitions" / "agents.memmap"
    raw = bytearray(f.read_bytes())
    raw[100] ^= 0xFF
    f.write_bytes(bytes(raw))
    with pytest.raises(DatasetError, match="agents.memmap.*corrupt"):
        load_dataset(bad)
    f.write_bytes(bytes(raw[:-16]))
    with pytest.raises(DatasetError, match="agents.memmap.*truncated"):
        load_dataset(bad)
    f.unlink()
    with pytest.raises(DatasetError, match="agents.memmap.*missing"):
        load_dataset(bad)
    (bad / "manifest.json").unlink()
    with pytest.raises(DatasetError, match="manifest.json is missing"):
        load_dataset(bad)


def test_several_directories(written):
    root, *_ = written
    ds = load_dataset([root / "a", root / "b"])
    n_tok = int(load_dataset(root / "a").map.batch_size[0])
    assert ds.transitions.batch_size[0] == 160 and ds.map.batch_size[0] == 2 * n_tok
    second = ds.transitions[80:]
    assert int(second["map_index"].min()) >= n_tok and second["dataset"].unique().tolist() == [1]
    assert len(ds.manifests) == 2 and json.dumps(ds.manifests[0]["episode_seeds"]) == "[3, 4]"


def test_bad_config():
    with pytest.raises(ValueError, match="action_noise"):
        CollectConfig("car_following", action_noise=-1.0)
    with pytest.raises(ValueError, match="episodes"):
        CollectConfig("car_following", episodes=0)


def test_existing_directory_refused(written):
    root, *_ = written
    with pytest.raises(DatasetError, match="exists"):
        collect(CollectConfig("car_following", episodes=1, max_steps=2), root / "a", progress=False)


def test_noise_is_seeded_per_episode():
    a, _, _ = collect(CollectConfig("car_following", episodes=1, seed=7, max_steps=5, action_noise=0.2), progress=False)
    b, _, _ = collect(CollectConfig("car_following", episodes=1, seed=7, max_steps=5, action_noise=0.2), progress=False)
    assert np.array_equal(a["action"].numpy(), b["action"].numpy())


def test_held_noise_changes_every_hold_steps():
    td, _, m = collect(CollectConfig("car_following", episodes=1, seed=8, max_steps=10, action_noise=0.05,
                                     noise_hold=5, reward=False), progress=False)
    steer_noise = (td["action"][:, 2] - td["expert_action"][:, 2]).numpy()  # steer stays inside [-1, 1] here
    assert np.allclose(steer_noise[:5], steer_noise[0], atol=1e-6) and np.allclose(steer_noise[5:], steer_noise[5], atol=1e-6)
    assert abs(steer_noise[0] - steer_noise[5]) > 1e-4 and m["noise_hold"] == 5
    with pytest.raises(ValueError, match="noise_hold"):
        CollectConfig("car_following", noise_hold=0)
