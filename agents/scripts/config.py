"""One frozen configuration per training run, saved beside its checkpoints (``config.json``)."""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agents.rl.modules import NetworkConfig
from unicve_sim.validation import check_fields

ALGOS = ("unicve", "sac", "bc")
#: where frames are collected: ``local`` (one environment, or ``ParallelEnv(workers)`` on this machine),
#: ``async`` (``workers`` one-environment collectors in their own processes, torchrl's
#: ``MultiAsyncCollector``: no environment waits for another between steps, at the price of a frame
#: order that depends on timing, so a run is not bit-reproducible) or ``ray`` (``workers`` remote
#: collectors through torchrl's Ray collector; agents.scripts.ray_backend)
BACKENDS = ("local", "async", "ray")
#: seeds the training environments draw from start at seed x TRAIN_SEED_STRIDE; validation and test
#: seeds lie far above every training seed, so no evaluation episode was ever trained on
TRAIN_SEED_STRIDE = 10_000
VALIDATION_SEEDS = tuple(range(900_000, 900_005))
TEST_SEED_BASE = 1_000_000


@dataclass(frozen=True)
class TrainConfig:
    """Everything a run depends on. ``curriculum``: tasks trained in order, ``frames`` split evenly
    (``task`` alone when empty). ``algo``: ``unicve`` (SAC with the world-model critic target and
    CTX-HG), ``sac`` (the same networks, ``blend = 0``), ``bc`` (behaviour cloning on ``bc_data``).
    ``workers``: environments of the ``local`` backend's ``ParallelEnv``, or the ``ray`` backend's remote
    collectors (one environment each; ``frames_per_batch`` is split evenly between them).
    ``demo_ratio``: the share of every SAC/UniCVE update batch drawn from the expert transitions of
    ``bc_data`` (:mod:`agents.rl.expert_replay`; ``round(batch_size x demo_ratio)`` of them, the rest from
    the agent's own replay), so the critics learn the values of good states the agent has not reached
    yet (SACfD, RLPD); 0 replays the agent's frames alone. ``target_entropy``: SAC's entropy target
    (None: torchrl's -dim(A) = -3). A behaviour-cloned actor starts far below it (about -9 nats on
    bus_route): the temperature then rises to widen the policy, and on the box [0, 1] x [0, 1] x [-1, 1]
    a wider TanhNormal is pulled toward the box's centre, half throttle and half brake."""

    algo: str = "unicve"
    task: str = "car_following"
    curriculum: tuple[str, ...] = ()
    frames: int = 20_000
    seed: int = 0
    workers: int = 1
    backend: str = "local"
    frames_per_batch: int = 200
    init_random_frames: int = 1_000
    batch_size: int = 256
    updates_per_frame: float = 0.5
    lr: float = 3e-4
    gamma: float = 0.99
    tau: float = 0.005
    alpha_init: float = 0.2
    target_entropy: float | None = None  # None: -dim(A)
    buffer_size: int = 100_000
    network: NetworkConfig = field(default_factory=NetworkConfig)
    bev_pool: int = 4
    intention_obs: str | None = None  # None or one of agents.rl.intention.INTENTION_SOURCES
    reward_without: tuple[str, ...] = ()  # ablations: drop whole reward terms ("r_l", "r_h")
    # the world-model critic target (UniCVE)
    world_model: str | None = None  # JTPWM checkpoint; None: the shipped one
    blend: float = 0.5  # weight of Q_w against the one-step TD target (0: plain SAC)
    wm_horizon: int = 10  # steps of 0.1 s the model's scenarios are scored over
    # behaviour cloning: pure (algo bc) or as a warm start of the actor
    bc_data: tuple[str, ...] = ()
    bc_steps: int = 0
    critic_warmup_updates: int = 500  # after a BC warm start: train the critics alone first
    # after a BC warm start, the actor's loss is TD3+BC's: bc_lambda x SAC loss / |Q| + MSE to the expert's
    # actions on a batch of the warm-start data (0: plain SAC actor loss)
    bc_lambda: float = 2.5
    steer_nll_beta: float = 0.0  # pedal-bins clones: the steer NLL weighted by variance**beta (utils.bc_loss)
    # BC batches draw the frames where the teacher starts the bus (utils.starting_frames) this many times as
    # often as the others: one or two such frames a stop against hundreds of standing ones (1: uniform)
    bc_start_weight: float = 1.0
    demo_ratio: float = 0.0  # share of each update batch replayed from bc_data's expert transitions
    # bookkeeping
    eval_every: int = 5_000
    eval_seeds: tuple[int, ...] = VALIDATION_SEEDS
    checkpoint_every: int = 5_000
    max_episode_steps: int | None = 1_500

    def __post_init__(self) -> None:
        check_fields(self)
        if self.algo not in ALGOS:
            raise ValueError(f"TrainConfig.algo must be one of {ALGOS}, got {self.algo!r}")
        ints = ("frames", "workers", "frames_per_batch", "batch_size", "buffer_size", "bev_pool", "wm_horizon",
                "eval_every", "checkpoint_every")
        for name in ints:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"TrainConfig.{name} must be an int >= 1, got {v!r}")
        for name in ("seed", "init_random_frames", "bc_steps", "critic_warmup_updates"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"TrainConfig.{name} must be an int >= 0, got {v!r}")
        for name, lo, hi in (("updates_per_frame", 0.0, 64.0), ("lr", 0.0, 1.0), ("gamma", 0.0, 1.0),
                             ("tau", 0.0, 1.0), ("alpha_init", 0.0, 100.0), ("blend", 0.0, 1.0),
                             ("bc_lambda", 0.0, 1e6), ("steer_nll_beta", 0.0, 1.0),
                             ("bc_start_weight", 0.0, 1e4)):
            v = getattr(self, name)
            ok = not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi
            if not ok or (name in ("lr", "alpha_init", "tau", "bc_start_weight") and v == 0):
                raise ValueError(f"TrainConfig.{name} must be a number in [{lo}, {hi}] (lr, tau, alpha_init, "
                                 f"bc_start_weight > 0), "
                                 f"got {v!r}")
        if self.backend not in BACKENDS:
            raise ValueError(f"TrainConfig.backend must be one of {BACKENDS}, got {self.backend!r}")
        if self.backend == "ray" and self.frames_per_batch % self.workers:
            raise ValueError(f"TrainConfig.frames_per_batch = {self.frames_per_batch} must split evenly between "
                             f"the {self.workers} Ray workers")
        if self.algo == "bc" and not self.bc_data:
            raise ValueError("TrainConfig.bc_data must name expert datasets for algo 'bc'")
        if self.bc_steps and not self.bc_data:
            raise ValueError("TrainConfig.bc_steps > 0 needs bc_data")
        if self.steer_nll_beta and not self.network.pedal_bins:
            raise ValueError(f"TrainConfig.steer_nll_beta = {self.steer_nll_beta} is for pedal-bins clones "
                             f"(network.pedal_bins >= 3); the TanhNormal clone's loss is the MSE")
        if self.network.pedal_bins and self.algo != "bc":
            raise ValueError(f"TrainConfig.network.pedal_bins = {self.network.pedal_bins} is for algo 'bc': "
                             f"{self.algo!r} trains a TanhNormal actor (set pedal_bins = 0)")
        te = self.target_entropy
        if te is not None and (isinstance(te, bool) or not isinstance(te, (int, float)) or not math.isfinite(te)):
            raise ValueError(f"TrainConfig.target_entropy must be None or a finite number, got {te!r}")
        r = self.demo_ratio
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not (0.0 <= r < 1.0):
            raise ValueError(f"TrainConfig.demo_ratio must be a number in [0, 1), got {r!r}")
        if r > 0:
            if not self.bc_data:
                raise ValueError(f"TrainConfig.demo_ratio = {r!r} > 0 needs bc_data (the expert datasets replayed)")
            if self.algo == "bc":
                raise ValueError(f"TrainConfig.demo_ratio = {r!r} is for algo 'sac' or 'unicve', not 'bc'")
            n = self.demo_batch
            if not 1 <= n < self.batch_size:
                raise ValueError(f"TrainConfig.demo_ratio = {r!r} of batch_size {self.batch_size} gives {n} expert "
                                 f"transitions: both shares of a batch need at least one")
        from agents.rl.intention import check_intention_source

        if self.intention_obs is not None:
            check_intention_source(self.intention_obs, "TrainConfig.intention_obs")
        if self.network.intention != (self.intention_obs is not None):
            raise ValueError("TrainConfig.network.intention must be set exactly when intention_obs is")
        m = self.max_episode_steps
        if m is not None and (isinstance(m, bool) or not isinstance(m, int) or m < 1):
            raise ValueError(f"TrainConfig.max_episode_steps must be None or an int >= 1, got {m!r}")
        import tasks

        for t in self.tasks:
            try:
                tasks.task_class(t)
            except KeyError as e:  # UnknownTaskError lists the valid tasks
                raise ValueError(f"TrainConfig: {e}") from None

    @property
    def tasks(self) -> tuple[str, ...]:
        return self.curriculum or (self.task,)

    @property
    def demo_batch(self) -> int:
        """Expert transitions in each update batch (``demo_ratio > 0``); the agent's replay gives the rest."""
        return round(self.batch_size * self.demo_ratio)

    @property
    def effective_blend(self) -> float:
        return self.blend if self.algo == "unicve" else 0.0

    def sensors(self) -> tuple[str, ...]:
        return ("bev",) if self.network.bev else ()

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        d = dict(d)
        d["network"] = NetworkConfig(**d.get("network", {}))
        for k in ("curriculum", "reward_without", "bc_data", "eval_seeds"):
            if k in d:
                d[k] = tuple(d[k])
        return cls(**d)

    def save(self, path: str | Path) -> None:
        from unicve_sim.io import atomic_write_text

        atomic_write_text(path, json.dumps(self.to_dict(), indent=1))

    @classmethod
    def load(cls, path: str | Path) -> TrainConfig:
        return cls.from_dict(json.loads(Path(path).read_text()))


__all__ = ["ALGOS", "BACKENDS", "TEST_SEED_BASE", "TRAIN_SEED_STRIDE", "VALIDATION_SEEDS", "TrainConfig"]
