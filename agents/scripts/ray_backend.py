"""Collection on Ray (``unicve-sim train --backend ray``): torchrl's ``RayCollector`` on a Ray runtime.

Each Ray worker is one remote torchrl ``Collector`` that builds and owns its environment (one simulator,
one CPU); the learner, the replay buffer, validation and checkpoints stay on the driver process. The
collector runs in sync mode: every batch holds ``frames_per_batch / workers`` frames from each worker
(stacked, worker ``i`` at index ``i``), and the driver pushes the policy weights to all workers after
each batch's updates (torchrl's ``RayWeightSyncScheme``: a gloo process group between the driver and
the workers).

Without an address, :func:`ray_runtime` starts a single-machine Ray cluster for the run, every Ray
service bound to 127.0.0.1, and stops it afterwards. With ``address`` it joins a running cluster
(``ray start --head`` / ``ray start --address``; docs/distributed.md) and leaves it running.
"""

from __future__ import annotations

import contextlib
import functools
import importlib.util
import os
from collections.abc import Iterator
from typing import Any

#: what one remote collector asks the Ray scheduler for: one core (one simulator) and the memory a
#: worker was measured to hold with headroom (docs/distributed.md)
WORKER_RESOURCES = {"num_cpus": 1, "memory": 1024 ** 3}
#: the local cluster's object store: a batch is a few hundred KiB of state observations
LOCAL_OBJECT_STORE_BYTES = 256 * 1024 ** 2
#: environment every worker process gets, on any node: headless rendering, one thread per simulator
WORKER_ENV_VARS = ("MUJOCO_GL", "PYOPENGL_PLATFORM")
#: Ray's own switch for a loopback-only (single-machine) cluster; it is read when ray is imported
_LOOPBACK_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
INSTALL_HINT = "--backend ray needs Ray: pip install -e '.[distributed]'"


def ray_installed() -> bool:
    return importlib.util.find_spec("ray") is not None


def _worker_runtime_env() -> dict[str, Any]:
    env = {k: os.environ[k] for k in WORKER_ENV_VARS if k in os.environ}
    env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    return {"env_vars": env}


@contextlib.contextmanager
def _loopback_only() -> Iterator[None]:
    """Make Ray advertise and bind 127.0.0.1 (its single-machine mode) for a cluster started here.

    Ray decides between its loopback and its network address from an environment switch read at import
    time (torchrl imports ray early), so the switch is set for the processes the cluster starts and the
    imported constant for this one; both are restored afterwards."""
    from ray._private import ray_constants

    old_env, old_const = os.environ.get(_LOOPBACK_ENV), ray_constants.ENABLE_RAY_CLUSTER
    os.environ[_LOOPBACK_ENV] = "0"
    ray_constants.ENABLE_RAY_CLUSTER = False
    try:
        yield
    finally:
        ray_constants.ENABLE_RAY_CLUSTER = old_const
        if old_env is None:
            os.environ.pop(_LOOPBACK_ENV, None)
        else:
            os.environ[_LOOPBACK_ENV] = old_env


@contextlib.contextmanager
def ray_runtime(address: str | None, workers: int) -> Iterator[dict[str, Any]]:
    """A Ray runtime for the block: join ``address``, or start a local cluster of ``workers`` CPUs bound
    to 127.0.0.1 (stopped on exit). A runtime this process already holds is used as it is. Yields where
    the cluster is and where its logs go."""
    if not ray_installed():
        raise ImportError(INSTALL_HINT)
    import ray

    started = False
    with contextlib.ExitStack() as stack:
        if not ray.is_initialized():
            common = {"include_dashboard": False, "log_to_driver": False, "runtime_env": _worker_runtime_env()}
            if address is None:
                stack.enter_context(_loopback_only())
                # "local": a new cluster even where RAY_ADDRESS or a `ray start` on this machine names one
                ray.init(address="local", num_cpus=workers, object_store_memory=LOCAL_OBJECT_STORE_BYTES, **common)
                if ray.util.get_node_ip_address() != "127.0.0.1":
                    ray.shutdown()
                    raise RuntimeError("the local Ray cluster did not bind to 127.0.0.1")
            else:
                ray.init(address=address, **common)
            started = True
        try:
            cpus = ray.cluster_resources().get("CPU", 0.0)
            if cpus < workers * WORKER_RESOURCES["num_cpus"]:
                raise ValueError(f"TrainConfig.workers = {workers} Ray workers need {workers} CPUs; the cluster at "
                                 f"{address or 'this machine'} offers {cpus:g}")
            from ray._private.worker import global_worker

            session = global_worker.node.get_session_dir_path() if global_worker.node is not None else None
            yield {"address": address or "local", "gcs_address": ray.get_runtime_context().gcs_address,
                   "nodes": sorted(n["NodeManagerAddress"] for n in ray.nodes() if n.get("Alive")),
                   "cluster_cpus": cpus, "logs": os.path.join(session, "logs") if session else None}
        finally:
            if started:
                ray.shutdown()


def worker_env(seed: int, **env_kwargs: Any):
    """A Ray worker's environment, built on the worker: ``make_env`` seeded with ``seed``, and the worker's
    torch generator seeded too (the policy samples its exploration noise there; unseeded, every worker
    process would draw the same noise)."""
    import torch

    from agents.rl.envs import make_env

    torch.manual_seed(seed)
    return make_env(seed=seed, **env_kwargs)


def make_ray_collector(env_kwargs: dict[str, Any], policy, workers: int, frames_per_batch: int,
                       total_frames: int, init_random_frames: int, seed: int):
    """torchrl's Ray collector: ``workers`` remote collectors, one environment each, built on the worker
    (:func:`worker_env`; worker ``i`` starts with seed ``seed + i``, as ``parallel_env``'s worker ``i``
    does), sync batches. A module policy's weights are pushed once before the first batch."""
    import torch
    from torchrl.collectors import Collector
    from torchrl.envs.utils import ExplorationType

    makers = [functools.partial(worker_env, seed + i, **env_kwargs) for i in range(workers)]
    collector = Collector(makers, policy=policy, backend="ray", num_collectors=workers, sync=True,
                          frames_per_batch=frames_per_batch, total_frames=total_frames,
                          init_random_frames=init_random_frames, exploration_type=ExplorationType.RANDOM,
                          backend_options={"remote_configs": dict(WORKER_RESOURCES)})
    try:
        if isinstance(policy, torch.nn.Module):  # a driver policy (benchmarks) has no weights to send
            collector.update_policy_weights_()
    except BaseException:
        collector.shutdown()
        raise
    return collector


__all__ = ["INSTALL_HINT", "WORKER_RESOURCES", "make_ray_collector", "ray_installed", "ray_runtime", "worker_env"]
