"""The driver interface and the registry the CLI uses."""

from __future__ import annotations

import importlib
from pathlib import Path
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


#: ``policy:PATH`` names a learned policy file (``unicve-sim train`` writes ``DIR/policy.pt``);
#: ``policy+SOURCE:PATH`` drives it with pedestrian intentions from SOURCE instead of the source it was
#: trained with (a policy trained on the ground truth, driven with what HGNN-MSTF recognises)
POLICY_PREFIX = "policy:"


def parse_policy_spec(spec: str) -> tuple[Path, str | None] | None:
    """(policy file, intention source or None) of a ``policy:PATH`` or ``policy+SOURCE:PATH`` spec; None
    for any other driver name."""
    head, sep, path = spec.partition(":")
    if not sep or not (head == "policy" or head.startswith("policy+")):
        return None
    if head == "policy":
        return Path(path), None
    from agents.rl.intention import check_intention_source

    source = head[len("policy+"):]
    check_intention_source(source, f"driver {spec!r}")
    return Path(path), source


def make_driver(name: str, **kwargs) -> Driver:
    policy = parse_policy_spec(name)
    if policy is not None:
        from agents.drivers.policy import PolicyDriver

        path, intention = policy
        return PolicyDriver(path, **({"intention": intention} if intention else {}), **kwargs)
    if name not in _DRIVERS:
        raise ValueError(f"unknown driver {name!r}; valid drivers: {', '.join(driver_names())}, "
                         f"or {POLICY_PREFIX}PATH for a learned policy")
    module, cls = _DRIVERS[name]
    return getattr(importlib.import_module(module), cls)(**kwargs)
