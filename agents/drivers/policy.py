"""A learned policy as a driver: ``make_driver("policy:runs/unicve/policy.pt")``.

The policy sees only its observations: the task's state vectors, the BEV when it was trained with one,
and pedestrians' intentions only when its training run gave it them (from HGNN-MSTF on the skeleton
views, or the ground truth if that run said so). No expert, reference planner or scenario script is
consulted. It acts with the mean of its action distribution.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict


class PolicyDriver:
    """``intention``: read pedestrian intentions from this source instead of the training run's (a policy
    trained on the ground truth, driven with what HGNN-MSTF recognises)."""

    def __init__(self, path: str | Path, intention: str | None = None):
        from agents.scripts.utils import load_policy

        p = Path(path)
        if not p.is_file():
            raise ValueError(f"policy file {str(p)!r} does not exist")
        self.path = p
        self.actor, self.payload = load_policy(p)
        self.bev_pool = int(self.payload["bev_pool"])
        from agents.rl.modules import NetworkConfig

        # the state vectors the network reads (in_keys less the BEV and the intentions, made here)
        self._obs_keys = [k for k in NetworkConfig(**self.payload["network"]).in_keys()
                          if k not in ("bev", "pedestrian_intent")]
        self.intention_obs = self.payload["intention_obs"] or None
        if intention is not None:
            if self.intention_obs is None:
                raise ValueError(f"policy {p} was trained without intentions: it cannot read them from "
                                 f"{intention!r}")
            from agents.rl.intention import check_intention_source

            check_intention_source(intention, f"policy {p}")
            self.intention_obs = intention
        self._intent = None
        self._env = None

    def reset(self, env) -> None:
        self._env = env
        net = self.payload["network"]
        if net.get("bev") and "bev" not in env.observation_spec():
            raise ValueError(f"policy {self.path} reads the BEV: load the task with sensors=('bev',)")
        if self.intention_obs is not None:
            from agents.rl.intention import make_intention

            self._intent = make_intention(self.intention_obs)
            self._intent.reset(env)

    def use_intentions_from(self, source) -> None:
        """Read intentions from ``source`` (anything with ``estimate(env)``) instead of running an own
        estimator: a recorder that already estimates them each step with the same source shares its
        estimate (HGNN-MSTF costs about as much as a simulator step). Call after ``reset``."""
        if self.intention_obs is None:
            raise ValueError(f"policy {self.path} was trained without intentions: nothing to share")
        self._intent = source

    def observation(self, timestep) -> TensorDict:
        from agents.rl.envs import intention_rows, pool_bev

        net = self.payload["network"]
        obs = timestep.observation
        td = {k: torch.as_tensor(np.asarray(obs[k], np.float32)) for k in self._obs_keys}
        if net.get("bev"):
            bev = torch.as_tensor(np.asarray(obs["bev"], np.float32))
            td["bev"] = pool_bev(bev, self.bev_pool) if self.bev_pool > 1 else bev
        if self._intent is not None:
            td["pedestrian_intent"] = intention_rows(self._env.task, self._intent.estimate(self._env))
        return TensorDict(td, batch_size=[])

    @torch.no_grad()
    def act(self, timestep) -> np.ndarray:
        from torchrl.envs.utils import ExplorationType, set_exploration_type

        if self._env is None:
            raise ValueError("call reset(env) before act()")
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            out = self.actor(self.observation(timestep))
        return out["action"].numpy().astype(np.float64)


__all__ = ["PolicyDriver"]
