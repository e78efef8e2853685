"""Gymnasium ids for every task: ``import unicve_sim.gym`` then ``gymnasium.make("unicve_sim/BusRoute-v0")``.

The id is the task name in CamelCase (``crosswalk_yield`` -> ``unicve_sim/CrosswalkYield-v0``); keyword
arguments of ``gymnasium.make`` go to :class:`agents.rl.gym_env.UnicveGymEnv` (``sensors``, ``reward``,
``episode``, ``task_options``, ``render_mode="rgb_array"``).
"""

from __future__ import annotations

import gymnasium

import tasks

NAMESPACE = "unicve_sim"


def gym_id(task: str) -> str:
    return f"{NAMESPACE}/{''.join(part.capitalize() for part in task.split('_'))}-v0"


def register_all() -> dict[str, str]:
    """Register one id per task (idempotent); returns {task: id}."""
    out = {}
    for name in tasks.names():
        env_id = gym_id(name)
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point="agents.rl.gym_env:UnicveGymEnv", kwargs={"task": name},
                               disable_env_checker=False)
        out[name] = env_id
    return out


IDS = register_all()

__all__ = ["IDS", "NAMESPACE", "gym_id", "register_all"]
