"""Train a driving policy with torchrl: UniCVE (SAC + the world-model critic + CTX-HG), SAC, or BC.

``unicve-sim train --algo unicve|sac|bc --task T --frames N --out DIR`` (``--curriculum T1 T2 ...``).
The script composes torchrl's pieces the way its sota-implementations do: a ``Collector`` over the
environment (``ParallelEnv`` with ``--workers 2``), a replay buffer on ``LazyMemmapStorage``, ``SACLoss``
(or :class:`agents.rl.objectives.JTPWMSACLoss`), ``SoftUpdate``, a CSV logger. Every ``checkpoint_every``
frames it writes the replay buffer into ``DIR/buffer_saved_<frames>_<updates>/``, then ``DIR/checkpoint.pt``
atomically (weights, optimisers, counters, random states, and the name and step of that buffer) and
``DIR/policy.pt`` (what ``--driver policy:DIR/policy.pt`` loads); ``--resume`` continues from the last
checkpoint with the buffer it names. Validation episodes (seeds ``VALIDATION_SEEDS``, never
trained on) are driven deterministically every ``eval_every`` frames. ``--backend async --workers N``
collects with N one-environment collectors in their own processes (torchrl's ``MultiAsyncCollector``; no
environment waits for another between steps, but the frame order depends on timing). ``--backend ray
--workers N [--address ADDR]`` collects through torchrl's Ray collector instead
(:mod:`agents.scripts.ray_backend`); the learner, logs and checkpoints stay in this process and are the
same as the local backend's.
``--demo-ratio X --bc-data DIR ...`` fills that share of every update batch with the recorded expert
transitions (:mod:`agents.rl.expert_replay`; a second replay buffer, rebuilt from the datasets on
``--resume``, which refuses datasets that changed since the checkpoint).
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import time
from pathlib import Path
from typing import Any

import torch

from agents.rl.intention import INTENTION_SOURCES
from agents.scripts.config import ALGOS, BACKENDS, TrainConfig
from agents.scripts.utils import (CHECKPOINT, POLICY, bc_dataset, bc_loss, bc_sample_weights, bc_step,
                                  env_kwargs, expert_replay, init_lazy_modules, load_checkpoint, make_loss,
                                  make_networks, make_optimisers, make_train_env, policy_payload, rng_state,
                                  save_checkpoint, set_rng_state, train_seed)

CHECKPOINT_KIND = "unicve-sim checkpoint"
#: saved replay buffers: ``buffer_saved_<frames>_<updates>/``, holding torchrl's dump and BUFFER_TAG
BUFFER_PREFIX = "buffer_saved_"
BUFFER_TAG = "unicve_step.json"
#: what earlier versions wrote: one untagged buffer directory, replaced in place
LEGACY_BUFFERS = ("buffer_saved", "buffer_saved.old", "buffer.tmp")


def evaluate(actor, cfg: TrainConfig, task: str, seeds: tuple[int, ...]) -> dict[str, float]:
    """Deterministic validation episodes on ``seeds`` (training episode rules): mean RC, DS, extended DS,
    return and collisions."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from agents.rl.envs import make_env

    kw = env_kwargs(cfg, task, training=True)  # the training episode rules (a test uses the leaderboard's)
    kw["with_scene"] = False
    env = make_env(**kw)
    rows = []
    try:
        for seed in seeds:
            env.set_seed(int(seed))
            with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
                td = env.rollout(20_000, policy=actor, break_when_any_done=True)
            res = env.last_record.result
            rows.append({"route_completion": res.route_completion, "driving_score": res.driving_score,
                         "extended_driving_score": res.extended_driving_score,
                         "return": float(td["next", "reward"].sum()),
                         "collisions": sum(n for t, n in res.infractions.items() if t.value.startswith("collision"))})
    finally:
        env.close()
    return {k: float(sum(r[k] for r in rows) / len(rows)) for k in rows[0]}


def frames_by_worker(shape: torch.Size, kept: int, workers: int) -> list[int]:
    """How many of the first ``kept`` frames of a batch each worker made: a ``ParallelEnv`` or Ray batch
    of shape (workers, T) stacks worker ``i``'s frames at index ``i``; a flat (T,) batch is one worker's."""
    if len(shape) == 1:
        return [min(kept, shape[0])] + [0] * (workers - 1)
    if len(shape) != 2 or shape[0] != workers:
        raise ValueError(f"a batch of shape {tuple(shape)} is not (workers={workers}, frames)")
    per = shape[1]
    return [max(0, min(per, kept - i * per)) for i in range(workers)]


class Trainer:
    """State of one run (so a checkpoint can restore all of it)."""

    def __init__(self, cfg: TrainConfig, out: Path, progress: bool = True, address: str | None = None):
        from torchrl.data import LazyMemmapStorage, ReplayBuffer
        from torchrl.data.replay_buffers.samplers import RandomSampler

        from agents.rl.envs import action_spec

        torch.set_num_threads(1)
        torch.manual_seed(cfg.seed)
        self.cfg, self.out, self.progress, self.address = cfg, out, progress, address
        self.spec = action_spec()
        self.actor, self.qvalue = make_networks(cfg, self.spec)
        init_lazy_modules(cfg, self.actor, self.qvalue)
        self.loss, self.updater, self.opt = None, None, {}  # a pedal-bins clone has no distribution for SAC
        if not cfg.network.pedal_bins:
            self.loss, self.updater = make_loss(cfg, self.actor, self.qvalue, self.spec)
            self.opt = make_optimisers(cfg, self.loss)
        self.bc_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.lr)
        self.buffer_dir = out / "buffer"
        shutil.rmtree(self.buffer_dir, ignore_errors=True)  # scratch space; the saved copies are BUFFER_PREFIX*
        self.saved_buffer: str | None = None  # the buffer directory the checkpoint on disk names
        self.rb = ReplayBuffer(storage=LazyMemmapStorage(cfg.buffer_size, scratch_dir=self.buffer_dir / "scratch"),
                               sampler=RandomSampler(), batch_size=cfg.batch_size - cfg.demo_batch)
        # the samplers of the expert data (the BC phase, TD3+BC's expert batches, the replayed expert share):
        # each its own seeded stream, saved with the checkpoint so a resumed run draws what it would have
        self.generators = {name: torch.Generator().manual_seed(cfg.seed + i)
                           for i, name in enumerate(("bc", "bc_actor", "expert"))}
        self.expert_rb: ReplayBuffer | None = None  # the expert transitions replayed (demo_ratio > 0)
        self.expert_data: dict[str, Any] | None = None  # what identifies bc_data (agents.rl.expert_replay)
        self._checkpoint_expert_data: dict[str, Any] | None = None  # the same, as the restored checkpoint saw it
        self.frames = 0
        self.updates = 0
        self.bc_done = 0
        self.stage = 0
        self.worker_frames = [0] * cfg.workers  # environment frames each worker (ParallelEnv or Ray) gave
        self.weight_sync_s: list[float] = []  # this session's per-batch policy pushes to the workers
        self.remote_frames = [0] * cfg.workers  # this session's frames each Ray worker says it delivered
        self.cluster: dict[str, Any] = {}
        self.history: list[dict[str, Any]] = []
        from torchrl.record.loggers.csv import CSVLogger

        self.logger = CSVLogger(exp_name="log", log_dir=str(out))

    # -- checkpoints ------------------------------------------------------------------------------------
    def state(self) -> dict[str, Any]:
        return {"kind": CHECKPOINT_KIND, "config": self.cfg.to_dict(), "frames": self.frames,
                "updates": self.updates, "bc_done": self.bc_done, "stage": self.stage,
                "loss": self.loss.state_dict() if self.loss is not None else {}, "opt": {k: o.state_dict() for k, o in self.opt.items()},
                "bc_opt": self.bc_opt.state_dict(), "rng": rng_state(), "worker_frames": list(self.worker_frames),
                "generators": {k: g.get_state() for k, g in self.generators.items()}, "expert_data": self.expert_data,
                "history": json.dumps(self.history),
                "policy": policy_payload(self.cfg, self.actor, self.frames, self.history[-1] if self.history else {})}

    def buffer_tag(self) -> dict[str, int]:
        """What identifies the replay buffer's state: the counters it changes with (``frames`` with every
        batch added, ``updates`` with every sample drawn) and its length."""
        return {"frames": self.frames, "updates": self.updates, "len": len(self.rb)}

    def save(self) -> None:
        """The replay buffer into a new directory named by its step, then the checkpoint naming it, then the
        policy; older buffer directories are removed only after that. Killed at any moment, the directory
        holds a checkpoint and the buffer it names, written at the same step (see :meth:`restore`)."""
        tag = self.buffer_tag()
        name = None
        if tag["len"]:
            name = f"{BUFFER_PREFIX}{tag['frames']:010d}_{tag['updates']:010d}"
            if name != self.saved_buffer:  # same name: the same state, already on disk and named by the checkpoint
                self._dump_buffer(self.out / name, tag)
        save_checkpoint(self.out / CHECKPOINT, {**self.state(), "buffer": {"dir": name, **tag}})
        self.saved_buffer = name
        save_checkpoint(self.out / POLICY, policy_payload(self.cfg, self.actor, self.frames,
                                                          self.history[-1] if self.history else {}))
        self._remove_stale_buffers(keep=name)

    def _dump_buffer(self, final: Path, tag: dict[str, int]) -> None:
        from unicve_sim.io import atomic_dir, atomic_write_json

        shutil.rmtree(final, ignore_errors=True)  # a save killed before its checkpoint: no checkpoint names it
        with atomic_dir(final) as tmp:
            self.rb.dumps(tmp)
            (tmp / "prefetch.pkl").unlink(missing_ok=True)  # torchrl's (empty) prefetch queue, a pickle: never read
            # the sizes too: a truncated memmap would be zero-filled back to its length, silently, on load
            files = {str(q.relative_to(tmp)): q.stat().st_size for q in sorted(tmp.rglob("*")) if q.is_file()}
            atomic_write_json(tmp / BUFFER_TAG, {**tag, "files": files})

    def _remove_stale_buffers(self, keep: str | None) -> None:
        """Every saved-buffer directory but ``keep``: older steps, saves killed before their checkpoint,
        temporary directories, and the untagged ``buffer_saved/`` of earlier versions."""
        for d in self.out.iterdir():
            stale = d.name.startswith((BUFFER_PREFIX, f".{BUFFER_PREFIX}")) or d.name in LEGACY_BUFFERS
            if stale and d.name != keep and d.is_dir():
                shutil.rmtree(d, ignore_errors=True)

    def restore(self) -> None:
        path = self.out / CHECKPOINT
        ck = load_checkpoint(path)
        if ck.get("kind") != CHECKPOINT_KIND:
            raise ValueError(f"{path} is not a training checkpoint")
        saved = TrainConfig.from_dict(ck["config"])
        if not same_run(saved, self.cfg):
            raise ValueError(f"--resume with a different configuration than {self.out / 'config.json'}")
        if self.loss is not None:
            self.loss.load_state_dict(ck["loss"])
        else:  # the actor alone (in the policy payload)
            self.actor.load_state_dict(ck["policy"]["actor"])
        for k, o in self.opt.items():
            o.load_state_dict(ck["opt"][k])
        self.bc_opt.load_state_dict(ck["bc_opt"])
        self.frames, self.updates = int(ck["frames"]), int(ck["updates"])
        self.bc_done, self.stage = int(ck["bc_done"]), int(ck["stage"])
        self.history = json.loads(ck["history"])
        self.worker_frames = [int(n) for n in ck.get("worker_frames", [0] * self.cfg.workers)]
        set_rng_state(ck["rng"])
        for k, state in ck.get("generators", {}).items():  # earlier versions: the streams start over, as they did
            self.generators[k].set_state(state)
        self._checkpoint_expert_data = ck.get("expert_data")
        if "buffer" in ck:
            self._restore_buffer(path, ck["buffer"])
            self._remove_stale_buffers(keep=self.saved_buffer)  # saves killed before their checkpoint
        else:  # an earlier version's checkpoint; its buffer_saved/ stays until the first new save
            self._restore_untagged_buffer(path)

    def _restore_buffer(self, path: Path, info: dict[str, Any]) -> None:
        """The buffer directory the checkpoint names, checked against the step it records; a missing,
        mismatched or unreadable one is an error (resuming on an empty buffer would silently change the run)."""
        from unicve_sim.io import read_json

        expected = {k: int(info[k]) for k in ("frames", "updates", "len")}
        if info["dir"] is None:
            return  # the buffer was empty when the checkpoint was written
        d = self.out / str(info["dir"])
        if not d.is_dir():
            raise ValueError(f"{path} names the replay buffer {d}, which is missing: restore that directory to "
                             f"resume, or start a new run in another --out")
        tag = read_json(d / BUFFER_TAG, "replay-buffer tag")
        step = {k: tag.get(k) for k in expected} if isinstance(tag, dict) else tag
        if step != expected:
            raise ValueError(f"replay buffer {d} is from {step}, not from the checkpoint's step {expected}")
        for rel, size in dict(tag.get("files", {})).items():
            f = d / rel
            have = f.stat().st_size if f.is_file() else None
            if have != size:
                raise ValueError(f"replay buffer file {f} is {'missing' if have is None else f'{have} bytes'}, "
                                 f"written as {size} bytes: truncated or damaged")
        pickles = sorted(str(q.relative_to(d)) for q in d.rglob("*") if q.suffix in (".pkl", ".pickle"))
        if pickles:
            raise ValueError(f"replay buffer {d} holds pickled files {pickles}: refused (a pickle can run code)")
        self._load_buffer(d, expected["len"])
        self.saved_buffer = d.name

    def _restore_untagged_buffer(self, path: Path) -> None:
        """A checkpoint from before the step tags: ``buffer_saved/`` is loaded if present, with a warning,
        since which step it is from cannot be told (only its length is checked)."""
        import sys

        legacy = self.out / LEGACY_BUFFERS[0]
        full = min(self.frames, self.cfg.buffer_size) if self.cfg.algo != "bc" else 0
        if not legacy.is_dir():
            if full:
                print(f"warning: {path} predates replay-buffer tags and {legacy} is missing: resuming at "
                      f"{self.frames} frames with an empty replay buffer", file=sys.stderr, flush=True)
            return
        self._load_buffer(legacy, None)
        if len(self.rb) != full:
            raise ValueError(f"replay buffer {legacy} holds {len(self.rb)} frames, but the checkpoint {path} at "
                             f"{self.frames} frames needs {full}: it is from another step (remove it to resume "
                             f"with an empty replay buffer)")
        print(f"warning: {path} predates replay-buffer tags: loaded {legacy} ({len(self.rb)} frames, the right "
              f"length; its step cannot be checked)", file=sys.stderr, flush=True)

    def _load_buffer(self, d: Path, length: int | None) -> None:
        try:
            self.rb.loads(d)
        except Exception as e:  # noqa: BLE001 - torchrl's json, memmap and shape errors alike
            first = str(e).strip().splitlines()[0] if str(e).strip() else ""
            raise ValueError(f"cannot read replay buffer {d}: truncated or corrupt ({type(e).__name__}: "
                             f"{first[:120]})") from None
        if length is not None and len(self.rb) != length:
            raise ValueError(f"replay buffer {d} holds {len(self.rb)} frames, its tag says {length}")

    # -- phases -------------------------------------------------------------------------------------------
    def load_expert_data(self) -> None:
        """``bc_data`` for behaviour cloning and TD3+BC, and with ``demo_ratio > 0`` as replayed transitions;
        a resumed run refuses datasets other than those its checkpoint was trained on."""
        from torchrl.data import LazyTensorStorage, ReplayBuffer
        from torchrl.data.replay_buffers.samplers import RandomSampler

        from agents.data.store import load_dataset
        from agents.rl.expert_replay import dataset_fingerprint

        cfg = self.cfg
        ds = load_dataset(list(cfg.bc_data))
        self.expert_data = dataset_fingerprint(cfg.bc_data, ds)
        saved = self._checkpoint_expert_data
        if saved is not None and saved != self.expert_data:
            raise ValueError(f"--resume: the expert datasets {list(cfg.bc_data)} changed since {self.out / CHECKPOINT} "
                             f"was written ({saved['transitions']} transitions, manifests sha256 "
                             f"{saved['manifest_sha256'][:12]} then; {self.expert_data['transitions']}, "
                             f"{self.expert_data['manifest_sha256'][:12]} now): start a new run in another --out")
        self._bc = bc_dataset(cfg.bc_data, cfg.network.in_keys(), ds)
        if cfg.demo_ratio > 0:
            data = expert_replay(cfg, ds)
            if len(data) < cfg.demo_batch:
                raise ValueError(f"the expert datasets {list(cfg.bc_data)} give {len(data)} transitions, fewer than "
                                 f"the {cfg.demo_batch} of a batch demo_ratio = {cfg.demo_ratio} asks for")
            self.expert_rb = ReplayBuffer(storage=LazyTensorStorage(len(data)), sampler=RandomSampler(),
                                          batch_size=cfg.demo_batch, generator=self.generators["expert"])
            self.expert_rb.extend(data)
            self._replay_keys = list(data.keys(include_nested=True, leaves_only=True))

    def behaviour_cloning(self) -> None:
        cfg = self.cfg
        steps = cfg.frames if cfg.algo == "bc" else cfg.bc_steps
        if self.bc_done >= steps:
            return
        data = self._bc
        gen = self.generators["bc"]
        weights = bc_sample_weights(data, cfg.bc_start_weight)
        from tqdm import tqdm

        bar = tqdm(total=steps, initial=self.bc_done, desc="behaviour cloning", disable=not self.progress, unit="step")
        while self.bc_done < steps:
            idx = (torch.randint(len(data), (cfg.batch_size,), generator=gen) if weights is None else
                   torch.multinomial(weights, cfg.batch_size, replacement=True, generator=gen))
            loss = bc_step(self.actor, self.bc_opt, data[idx], cfg.steer_nll_beta)
            self.bc_done += 1
            bar.update(1)
            if self.bc_done % 200 == 0 or self.bc_done == steps:
                bar.set_postfix(mse=f"{loss:.4f}")
                self.logger.log_scalar("bc_mse", loss, step=self.bc_done)
            if cfg.algo == "bc" and self.bc_done % cfg.checkpoint_every == 0:
                self.frames = min(self.bc_done * cfg.batch_size, len(data))
                self._evaluate()
                self.save()
        bar.close()
        if cfg.algo == "bc":
            self.frames = len(data)  # environment frames the clone learned from (the dataset's)

    def reinforcement(self) -> None:
        if self.cfg.backend == "ray":
            from agents.scripts.ray_backend import ray_runtime

            with ray_runtime(self.address, self.cfg.workers) as self.cluster:
                self._collect_and_learn()
        else:
            self._collect_and_learn()

    def _make_collector(self, task: str, stage: int, total_frames: int, random_frames: int):
        """(collector, env to close after it or None): the local, async or Ray backend's."""
        cfg = self.cfg
        if cfg.backend == "ray":
            from agents.scripts.ray_backend import make_ray_collector

            return make_ray_collector(env_kwargs(cfg, task), self.actor, cfg.workers, cfg.frames_per_batch,
                                      total_frames, random_frames, train_seed(cfg, stage)), None
        from torchrl.collectors import Collector
        from torchrl.envs.utils import ExplorationType

        if cfg.backend == "async":
            import functools

            from torchrl.collectors import MultiAsyncCollector
            from torchrl.weight_update import SharedMemWeightSyncScheme

            from agents.rl.envs import make_env

            fn = functools.partial(make_env, **env_kwargs(cfg, task))
            # atomic: each worker acts with a private copy of the actor, replaced whole at every
            # update_policy_weights_(), never with weights an optimiser step is halfway through
            collector = MultiAsyncCollector([fn] * cfg.workers, policy=self.actor,
                                            frames_per_batch=cfg.frames_per_batch, total_frames=total_frames,
                                            init_random_frames=random_frames, exploration_type=ExplorationType.RANDOM,
                                            weight_sync_schemes={"policy": SharedMemWeightSyncScheme(atomic=True)})
            collector.set_seed(train_seed(cfg, stage))  # worker i's environment: that seed + i
            return collector, None

        env = make_train_env(cfg, task, stage)
        return Collector(env, policy=self.actor, frames_per_batch=cfg.frames_per_batch, total_frames=total_frames,
                         init_random_frames=random_frames, exploration_type=ExplorationType.RANDOM), env

    def _collect_and_learn(self) -> None:
        from tqdm import tqdm

        cfg = self.cfg
        per_stage = math.ceil(cfg.frames / len(cfg.tasks))
        bar = tqdm(total=cfg.frames, initial=self.frames, desc=f"{cfg.algo}", disable=not self.progress, unit="frame")
        next_eval = (self.frames // cfg.eval_every + 1) * cfg.eval_every
        next_ckpt = (self.frames // cfg.checkpoint_every + 1) * cfg.checkpoint_every
        debt = 0.0
        while self.frames < cfg.frames:
            self.stage = min(self.frames // per_stage, len(cfg.tasks) - 1)
            task = cfg.tasks[self.stage]
            stage_end = min((self.stage + 1) * per_stage, cfg.frames)
            random_left = max(cfg.init_random_frames - self.frames, 0) if cfg.bc_steps == 0 else 0
            collector, env = self._make_collector(task, self.stage * 100 + self.frames // cfg.frames_per_batch,
                                                  stage_end - self.frames, random_left)
            try:
                for batch in collector:
                    data = batch.reshape(-1)[: stage_end - self.frames]  # the collector rounds up to whole batches
                    if cfg.backend != "async":  # an async batch comes from one worker, which it does not say
                        for i, k in enumerate(frames_by_worker(batch.shape, data.numel(), cfg.workers)):
                            self.worker_frames[i] += k
                    self.rb.extend(data.cpu())
                    n = data.numel()
                    self.frames += n
                    bar.update(n)
                    metrics: dict[str, float] = {}
                    if self._can_update():
                        debt += n * cfg.updates_per_frame
                        while debt >= 1.0:
                            metrics = self._update()
                            debt -= 1.0
                    t_sync = time.perf_counter()
                    collector.update_policy_weights_()
                    if cfg.backend == "ray":  # the local collector runs the learner's own module: nothing moves
                        self.weight_sync_s.append(time.perf_counter() - t_sync)
                        self.logger.log_scalar("collect/weight_sync_s", self.weight_sync_s[-1], step=self.frames)
                    self.logger.log_scalar("train/reward_per_frame", float(data["next", "reward"].mean()),
                                           step=self.frames)
                    for k, v in metrics.items():
                        self.logger.log_scalar(f"train/{k}", v, step=self.frames)
                    if metrics:
                        bar.set_postfix(q=f"{metrics['loss_qvalue']:.2f}", alpha=f"{metrics['alpha']:.3f}")
                    if self.frames >= next_eval:
                        self._evaluate()
                        next_eval += cfg.eval_every
                    if self.frames >= next_ckpt:
                        self.save()
                        next_ckpt += cfg.checkpoint_every
                    if self.frames >= stage_end:
                        break
                if cfg.backend == "ray":  # each worker's own count of the frames it delivered
                    stats = collector.stats("per_worker")
                    for i in range(cfg.workers):
                        self.remote_frames[i] += int(stats.get(f"worker_{i}/frames", 0))
            finally:
                collector.shutdown()
                if env is not None and not env.is_closed:
                    env.close()
        bar.close()

    def collection_summary(self) -> dict[str, Any]:
        """Where the frames came from; for Ray, this session's weight-sync cost per batch."""
        out: dict[str, Any] = {"backend": self.cfg.backend, "workers": self.cfg.workers,
                               "worker_frames": None if self.cfg.backend == "async" else list(self.worker_frames)}
        if self.cfg.backend == "ray":
            sync = self.weight_sync_s
            out.update(cluster=self.cluster, worker_reported_frames=list(self.remote_frames),
                       weight_syncs=len(sync),
                       weight_sync_s_mean=sum(sync) / len(sync) if sync else None,
                       weight_sync_s_max=max(sync) if sync else None)
        return out

    def _can_update(self) -> bool:
        """Whether the buffers can fill a batch: with expert replay, the agent's buffer its own share (the
        expert buffer holds at least its share, :meth:`load_expert_data`)."""
        cfg = self.cfg
        if self.expert_rb is not None:
            return len(self.rb) >= cfg.batch_size - cfg.demo_batch
        return len(self.rb) >= min(cfg.init_random_frames, cfg.batch_size) or cfg.bc_steps > 0

    def _sample(self):
        """One update batch: the agent's replay alone, or ``demo_batch`` expert transitions followed by the
        agent's share, both cut to the entries the loss reads (:func:`agents.rl.expert_replay.transition_keys`)."""
        if self.expert_rb is None:
            return self.rb.sample()
        own = self.rb.sample().select(*self._replay_keys)  # the agent's buffer samples its share
        return torch.cat([self.expert_rb.sample(), own], 0)

    def _update(self) -> dict[str, float]:
        batch = self._sample()
        out = self.loss(batch)
        # SACLoss detaches the critic in the actor's loss and the actor in the critic's: one backward
        # a cloned actor waits for the critics to learn its values before they move it
        cfg = self.cfg
        warm = cfg.bc_steps > 0 and self.updates < cfg.critic_warmup_updates
        actor_loss = out["loss_actor"]
        bc_mse = None
        if cfg.bc_steps > 0 and cfg.bc_lambda > 0:  # TD3+BC: stay near the expert where the critic is unsure
            idx = torch.randint(len(self._bc), (cfg.batch_size,), generator=self.generators["bc_actor"])
            bc_mse = bc_loss(self.actor, self._bc[idx])
            actor_loss = cfg.bc_lambda * actor_loss / actor_loss.detach().abs().clamp(min=1.0) + bc_mse
        total = out["loss_qvalue"] if warm else out["loss_qvalue"] + actor_loss + out["loss_alpha"]
        for opt in self.opt.values():
            opt.zero_grad()
        total.backward()
        for name, opt in self.opt.items():
            if not (warm and name != "critic"):
                opt.step()
        self.updater.step()
        self.updates += 1
        m = {k: float(v.detach()) for k, v in out.items() if v.numel() == 1}
        if bc_mse is not None:
            m["actor_bc_mse"] = float(bc_mse.detach())
        q_w = getattr(self.loss, "last_q_w", None)
        if q_w is not None:
            m["q_w_mean"] = float(q_w.mean())
        for v in m.values():
            if not math.isfinite(v):
                raise FloatingPointError(f"non-finite loss after {self.updates} updates: {m}")
        return m

    def _evaluate(self) -> None:
        cfg = self.cfg
        task = cfg.tasks[min(self.stage, len(cfg.tasks) - 1)]
        t0 = time.perf_counter()
        res = evaluate(self.actor, cfg, task, cfg.eval_seeds)
        row = {"frames": self.frames, "updates": self.updates, "task": task, **res,
               "eval_wall_s": time.perf_counter() - t0}
        self.history.append(row)
        for k, v in res.items():
            self.logger.log_scalar(f"eval/{k}", v, step=self.frames)
        if self.progress:
            print(json.dumps(row), flush=True)


#: what a resumed run may change: how long it goes on and how often it reports
EXTENDABLE = ("frames", "eval_every", "checkpoint_every")


def same_run(a: TrainConfig, b: TrainConfig) -> bool:
    from dataclasses import replace

    return replace(a, **{k: getattr(b, k) for k in EXTENDABLE}) == b


def train(cfg: TrainConfig, out: str | Path, resume: bool = False, progress: bool = True,
          address: str | None = None) -> dict[str, Any]:
    """Run ``cfg`` into ``out``; returns the final evaluation and counters. ``address``: the Ray cluster of
    the ``ray`` backend (None: a local one for this run)."""
    out = Path(out)
    if (out / CHECKPOINT).exists() and not resume:
        raise ValueError(f"{out} already holds a run; pass --resume to continue it or choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    if resume and (out / "config.json").exists():
        saved = TrainConfig.load(out / "config.json")
        if not same_run(saved, cfg):
            raise ValueError(f"--resume with a different configuration than {out / 'config.json'}")
    cfg.save(out / "config.json")
    t0 = time.perf_counter()
    tr = Trainer(cfg, out, progress, address)
    if resume and (out / CHECKPOINT).exists():
        tr.restore()
    if cfg.bc_data:
        tr.load_expert_data()
        tr.behaviour_cloning()
    if cfg.algo != "bc":
        tr.reinforcement()
    if not tr.history or tr.history[-1]["frames"] != tr.frames:
        tr._evaluate()
    tr.save()
    result = {"frames": tr.frames, "updates": tr.updates, "bc_steps": tr.bc_done, "wall_s": time.perf_counter() - t0,
              "collection": tr.collection_summary(), "final": tr.history[-1], "history": tr.history}
    from unicve_sim.io import atomic_write_json

    atomic_write_json(out / "result.json", result)
    return result


def build_parser() -> argparse.ArgumentParser:
    d = TrainConfig()
    p = argparse.ArgumentParser(prog="unicve-sim train", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--algo", choices=ALGOS, default=d.algo, help="unicve (world-model critic), sac, or bc")
    p.add_argument("--task", default=d.task, help="task to train on (without --curriculum)")
    p.add_argument("--curriculum", nargs="*", default=[], help="tasks in order; --frames split evenly")
    p.add_argument("--frames", type=int, default=d.frames, help="environment frames (bc: gradient steps)")
    p.add_argument("--seed", type=int, default=d.seed, help="training seed (networks, environments, sampling)")
    p.add_argument("--workers", type=int, default=d.workers,
                   help="local: environments in a ParallelEnv (1: none); async, ray: collectors, one env each")
    p.add_argument("--backend", choices=BACKENDS, default=d.backend,
                   help="local: one collector (ParallelEnv with --workers > 1); async: --workers collector processes "
                        "that never wait for each other (torchrl's MultiAsyncCollector; ~1.7x ParallelEnv(2)'s "
                        "frames/s on 2 cores, frame order not reproducible); ray: torchrl's Ray collector")
    p.add_argument("--address", default=None,
                   help="ray: the cluster to join (HEAD_IP:6379, or 'auto'); default: a local one bound to 127.0.0.1")
    p.add_argument("--out", required=True, type=Path, help="run directory: config, log, checkpoints, policy")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    p.add_argument("--bev", action="store_true", help="CTX-HG on the BEV (the bev sensor on)")
    p.add_argument("--knn-k", type=int, default=d.network.knn_k, help="CTX-HG hyperedge size K")
    p.add_argument("--intention-obs", choices=INTENTION_SOURCES, default=None,
                   help="give the policy pedestrians' intentions (ground truth, or HGNN-MSTF)")
    p.add_argument("--intent-summary", action="store_true",
                   help="with --intention-obs: the highest P(pickup), P(yield) straight into the state MLP too")
    p.add_argument("--bus-stop-obs", action="store_true",
                   help="give the policy the next bus bay (bus_stop_ahead: where a pickup can count)")
    p.add_argument("--oncoming-obs", action="store_true",
                   help="give the policy the nearest car coming in the opposite lane out to 150 m (oncoming_ahead)")
    p.add_argument("--lead-obs", action="store_true",
                   help="give the policy the nearest actor in its corridor ahead out to 100 m (lead_ahead)")
    p.add_argument("--no-last-action", dest="last_action", action="store_false",
                   help="the policy without its last throttle, brake and steer (ego_state's last three columns)")
    p.add_argument("--pedal-bins", type=int, default=d.network.pedal_bins,
                   help="bc: a categorical over this many pedal values (one mode, not the average; 0: MSE)")
    p.add_argument("--steer-nll-beta", type=float, default=d.steer_nll_beta,
                   help="with --pedal-bins: beta of the steer's beta-NLL (0: plain NLL; 1: squared-error gradients)")
    p.add_argument("--bc-start-weight", type=float, default=d.bc_start_weight,
                   help="BC batches draw frames where the teacher starts the bus (below 1 m/s, pedal on) this "
                        "many times as often (1: uniform)")
    p.add_argument("--reward-without", nargs="*", default=[], choices=("r_b", "r_h", "r_t", "r_l"),
                   help="reward terms to drop (ablations)")
    p.add_argument("--blend", type=float, default=d.blend, help="weight of Q_w in the critic target (unicve)")
    p.add_argument("--wm-horizon", type=int, default=d.wm_horizon, help="steps the world-model return covers")
    p.add_argument("--world-model", default=None, help="JTPWM checkpoint (default: the shipped one)")
    p.add_argument("--bc-data", nargs="*", default=[], help="expert datasets (unicve-sim data collect)")
    p.add_argument("--bc-steps", type=int, default=d.bc_steps, help="behaviour-cloning warm-start steps")
    p.add_argument("--bc-lambda", type=float, default=d.bc_lambda,
                   help="after a warm start: TD3+BC weight of the SAC actor loss against the expert MSE")
    p.add_argument("--demo-ratio", type=float, default=d.demo_ratio,
                   help="share of every update batch replayed from the --bc-data expert transitions (sac, unicve)")
    p.add_argument("--target-entropy", type=float, default=d.target_entropy,
                   help="SAC's entropy target (default: -dim(A) = -3; a cloned actor starts near -9)")
    p.add_argument("--batch-size", type=int, default=d.batch_size, help="replay sample size")
    p.add_argument("--updates-per-frame", type=float, default=d.updates_per_frame, help="update-to-data ratio")
    p.add_argument("--frames-per-batch", type=int, default=d.frames_per_batch, help="collector batch")
    p.add_argument("--init-random-frames", type=int, default=d.init_random_frames,
                   help="random-action frames before learning (0 with a BC warm start)")
    p.add_argument("--lr", type=float, default=d.lr, help="Adam learning rate")
    p.add_argument("--gamma", type=float, default=d.gamma, help="discount")
    p.add_argument("--eval-every", type=int, default=d.eval_every, help="frames between validation runs")
    p.add_argument("--checkpoint-every", type=int, default=d.checkpoint_every, help="frames between checkpoints")
    p.add_argument("--max-episode-steps", type=int, default=d.max_episode_steps, help="truncate training episodes")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def config_from_args(a: argparse.Namespace) -> TrainConfig:
    from agents.rl.modules import NetworkConfig

    net = NetworkConfig(bev=a.bev, knn_k=a.knn_k, intention=a.intention_obs is not None,
                        intent_summary=a.intent_summary, bus_stop=a.bus_stop_obs,
                        oncoming=a.oncoming_obs, lead=a.lead_obs, last_action=a.last_action,
                        pedal_bins=a.pedal_bins)
    return TrainConfig(algo=a.algo, task=a.task, curriculum=tuple(a.curriculum), frames=a.frames, seed=a.seed,
                       workers=a.workers, backend=a.backend, network=net, intention_obs=a.intention_obs,
                       reward_without=tuple(a.reward_without), blend=a.blend, wm_horizon=a.wm_horizon,
                       world_model=a.world_model, bc_data=tuple(a.bc_data), bc_steps=a.bc_steps, bc_lambda=a.bc_lambda,
                       steer_nll_beta=a.steer_nll_beta, bc_start_weight=a.bc_start_weight,
                       demo_ratio=a.demo_ratio, target_entropy=a.target_entropy,
                       batch_size=a.batch_size, updates_per_frame=a.updates_per_frame,
                       frames_per_batch=a.frames_per_batch, init_random_frames=a.init_random_frames, lr=a.lr,
                       gamma=a.gamma, eval_every=a.eval_every, checkpoint_every=a.checkpoint_every,
                       max_episode_steps=a.max_episode_steps)


def main(argv=None) -> int:
    p = build_parser()
    a = p.parse_args(argv)
    try:
        cfg = config_from_args(a)
    except (ValueError, KeyError) as e:
        p.error(str(e))
    if a.address is not None and cfg.backend != "ray":
        p.error(f"--address {a.address!r} is for --backend ray (got --backend {cfg.backend})")
    if cfg.backend == "ray":
        from agents.scripts.ray_backend import INSTALL_HINT, ray_installed

        if not ray_installed():
            p.error(INSTALL_HINT)
    res = train(cfg, a.out, resume=a.resume, progress=not a.no_progress, address=a.address)
    print(json.dumps({k: v for k, v in res.items() if k != "history"}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
