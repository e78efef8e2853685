"""The driver interface and the registry the CLI uses."""

from __future__ import annotations

import importlib
from typing import Protocol

import numpy as np

_DRIVERS: dict[str, tuple[str, str]] = {
    "pure_pursuit": ("agents.drivers.pure_pursuit", "PurePursuitDriver"),
    "full_throttle": ("agents.drivers.naive", "FullThrottleDriver"),
    "no_interaction": ("agents.drivers.baselines", "NoInteractionDriver"),
    "expert": ("agents.drivers.expert", "ExpertDriver"),
    "expert_on_request": ("agents.drivers.expert", "RequestExpertDriver"),
}


class Driver(Protocol):
    """``reset`` at the start of an episode (may read ``env.task`` for privileged drivers); ``act`` per step."""

    def reset(self, env) -> None: ...

    def act(self, timestep) -> np.ndarray: ...


def register_driver(name: str, module: str, cls: str) -> None:
    _DRIVERS[name] = (module, cls)


def driver_names() -> list[str]:
    return sorted(_DRIVERS)


#: ``policy:PATH`` names a learned policy file (``unicve-sim train`` writes ``DIR/policy.pt``)
POLICY_PREFIX = "policy:"


def make_driver(name: str, **kwargs) -> Driver:
    if name.startswith(POLICY_PREFIX):
        from agents.drivers.policy import PolicyDriver

        return PolicyDriver(name[len(POLICY_PREFIX):], **kwargs)
    if name not in _DRIVERS:
        raise ValueError(f"unknown driver {name!r}; valid drivers: {', '.join(driver_names())}, "
                         f"or {POLICY_PREFIX}PATH for a learned policy")
    module, cls = _DRIVERS[name]
    return getattr(importlib.import_module(module), cls)(**kwargs)
