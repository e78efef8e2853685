"""Training collection on Ray (``--backend ray``): a local two-worker cluster bound to 127.0.0.1 trains a
few hundred frames, both workers' frames reach the learner, the checkpoint loads weights-only and the run
resumes; no Ray process outlives the run.

Without Ray installed (the ``distributed`` extra) the Ray checks skip, except where ``CI=true``: there they
are mandatory (``.ci/run`` installs the extra)."""

from __future__ import annotations

import math
import os
import time
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from agents.rl.modules import NetworkConfig
from agents.scripts.config import TrainConfig

SMALL = dict(task="car_following", frames=240, frames_per_batch=60, init_random_frames=60, batch_size=32,
             updates_per_frame=0.25, eval_every=10_000, checkpoint_every=120, eval_seeds=(900_000,),
             max_episode_steps=60, buffer_size=2_000, network=NetworkConfig(hidden=32, actor_feat=16))
RAY_NEEDED = "Ray is not installed (pip install -e '.[distributed]')"


def require_ray() -> None:
    """Skip without Ray, unless CI=true: there the Ray backend's checks are mandatory."""
    from agents.scripts.ray_backend import ray_installed

    if ray_installed():
        return
    if os.environ.get("CI", "").strip().lower() == "true":
        pytest.fail(f"{RAY_NEEDED} (CI=true: this check may not be skipped)")
    pytest.skip(f"{RAY_NEEDED} (skipped here; mandatory where CI=true, which .ci/run sets)")


def ray_processes() -> dict[int, str]:
    """pid -> command line of every Ray service or worker process on this machine."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
        except OSError:
            continue
        marks = ("raylet", "gcs_server", "ray/_private/", "ray/dashboard/", "ray/autoscaler/")
        if cmd.startswith("ray::") or any(k in cmd for k in marks):
            out[int(d.name)] = cmd
    return out


def left_running(before: dict[int, str], wait_s: float = 20.0) -> dict[int, str]:
    """Ray processes that were not there ``before`` and are still alive after up to ``wait_s``."""
    deadline = time.monotonic() + wait_s
    while True:
        new = {p: c for p, c in ray_processes().items() if p not in before}
        if not new or time.monotonic() > deadline:
            return new
        time.sleep(0.5)


def test_ray_backend_trains_on_two_local_workers_checkpoints_and_resumes(tmp_path):
    require_ray()
    from agents.scripts.train import train
    from agents.scripts.utils import load_policy

    before = ray_processes()
    cfg = TrainConfig(algo="sac", seed=1, backend="ray", workers=2, **SMALL)
    res = train(cfg, tmp_path / "run", progress=False)
    assert res["frames"] == 240 and res["updates"] > 0
    col = res["collection"]
    assert col["backend"] == "ray" and col["workers"] == 2
    assert col["worker_frames"] == [120, 120]  # sync batches: 30 frames from each worker, 4 batches
    assert col["worker_reported_frames"] == [120, 120]  # what each Ray actor counted on its side
    cluster = col["cluster"]
    assert cluster["address"] == "local" and cluster["cluster_cpus"] == 2
    assert cluster["gcs_address"].startswith("127.0.0.1:") and cluster["nodes"] == ["127.0.0.1"]
    assert col["weight_syncs"] == 4 and math.isfinite(col["weight_sync_s_mean"]) and col["weight_sync_s_mean"] > 0
    sync_log = list((tmp_path / "run" / "log").rglob("weight_sync_s.csv"))
    assert sync_log and len(sync_log[0].read_text().splitlines()) == 4
    assert not left_running(before), "Ray processes outlived the run"

    ck = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=True)
    assert ck["frames"] == 240 and ck["worker_frames"] == [120, 120]
    assert ck["config"]["backend"] == "ray" and ck["config"]["workers"] == 2
    _, payload = load_policy(tmp_path / "run" / "policy.pt")
    assert payload["frames"] == 240 and payload["algo"] == "sac"

    # --resume on the same backend goes on from the checkpoint with a fresh cluster
    res2 = train(replace(cfg, frames=300), tmp_path / "run", resume=True, progress=False)
    assert res2["frames"] == 300 and res2["updates"] > res["updates"]
    assert res2["collection"]["worker_frames"] == [150, 150]
    assert res2["collection"]["worker_reported_frames"] == [30, 30]  # this session's actors: one batch
    assert not left_running(before), "Ray processes outlived the resumed run"


def test_ray_runtime_is_loopback_and_refuses_more_workers_than_cpus():
    require_ray()
    import ray

    from agents.scripts.ray_backend import ray_runtime

    before = ray_processes()
    with ray_runtime(None, 1) as info:
        assert info["nodes"] == ["127.0.0.1"] and info["gcs_address"].startswith("127.0.0.1:")
        assert info["logs"] and Path(info["logs"]).is_dir()
        with pytest.raises(ValueError, match="workers = 3 Ray workers need 3 CPUs"), ray_runtime(None, 3):
            pass  # joins the runtime already held: one CPU
        assert ray.is_initialized()  # an inner block never stops a runtime it did not start
    assert not ray.is_initialized()
    assert not left_running(before), "Ray processes outlived the runtime"


def test_backend_config_and_cli_reject_bad_values():
    from agents.scripts.train import build_parser, config_from_args, frames_by_worker, main

    with pytest.raises(ValueError, match="TrainConfig.backend"):
        TrainConfig(backend="spark")
    with pytest.raises(ValueError, match="frames_per_batch = 61"):
        TrainConfig(backend="ray", workers=2, frames_per_batch=61)
    TrainConfig(backend="local", workers=2, frames_per_batch=61)  # a ParallelEnv takes any batch
    a = build_parser().parse_args(["--backend", "ray", "--workers", "4", "--frames-per-batch", "200", "--out", "x"])
    cfg = config_from_args(a)
    assert cfg.backend == "ray" and cfg.workers == 4 and a.address is None
    with pytest.raises(SystemExit):
        main(["--address", "10.1.2.3:6379", "--out", "x"])  # an address without --backend ray
    assert frames_by_worker(torch.Size([2, 30]), 60, 2) == [30, 30]
    assert frames_by_worker(torch.Size([2, 30]), 40, 2) == [30, 10]  # the last batch cut to the frame budget
    assert frames_by_worker(torch.Size([50]), 20, 1) == [20]
    with pytest.raises(ValueError, match="not \\(workers=3"):
        frames_by_worker(torch.Size([2, 30]), 60, 3)


def test_each_ray_worker_seeds_its_environment_and_its_exploration_noise():
    from agents.scripts.ray_backend import worker_env

    env = worker_env(7, task="car_following")
    try:
        drawn = torch.rand(4)  # what the worker's policy would sample its noise from
        torch.manual_seed(7)
        assert torch.equal(drawn, torch.rand(4))
        first = env.reset().select("ego_state", "actors")
    finally:
        env.close()
    from agents.rl.envs import make_env

    ref = make_env("car_following", seed=7)
    try:
        second = ref.reset().select("ego_state", "actors")  # the episode a ParallelEnv worker seeded 7 starts
        assert all(torch.equal(first[k], second[k]) for k in ("ego_state", "actors"))
    finally:
        ref.close()

