"""The world model's inputs for the current step, built online while an environment runs.

JTPWM reads 1 s of history of the bus and the actors nearest to it, plus the map tokens around the bus,
all in the bus frame (``agents.world_model.data.gather_windows``). A training environment keeps the last
10 scene snapshots (``agents.data.scene``) and hands the window out with every observation, so a replay
buffer holds what the world-model critic needs to score an action (``agents.rl.objectives``).
"""

from __future__ import annotations

from collections import deque

import numpy as np
import torch
from tensordict import TensorDict

from agents.data.scene import MapConfig, build_map_tokens, nearest_tokens, scene_agents
from agents.world_model.data import HISTORY, HORIZON, WindowConfig, gather_windows

#: the entries of a window the model reads (the future and the recorded plan are not known online)
INPUT_KEYS = ("hist", "size", "kind", "valid", "map_pts", "map_type", "map_signal", "map_mask")


class WorldModelInputs:
    """Rolling scene history of one environment -> the model's input window for the current step."""

    def __init__(self, task, window: WindowConfig = WindowConfig(), map_config: MapConfig = MapConfig()):
        self.window = window
        self.map_config = map_config
        tokens = build_map_tokens(task.network, map_config)
        self.map_table = TensorDict({"points": torch.as_tensor(tokens.points), "kind": torch.as_tensor(tokens.kind),
                                     "signal": torch.as_tensor(tokens.signal)}, batch_size=[tokens.n])
        self._tokens = tokens
        self._bus_size = (float(task.bus.spec.length), float(task.bus.spec.width))
        self._hist: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=HISTORY)

    def reset(self) -> None:
        self._hist.clear()

    def step(self, world) -> dict[str, torch.Tensor]:
        """Push the snapshot; the window ending at it (a short history repeats its first snapshot)."""
        agents, present = scene_agents(world, self._bus_size)
        self._hist.append((agents, present))
        frames = list(self._hist)
        frames = [frames[0]] * (HISTORY - len(frames)) + frames
        # the gatherer also reads HORIZON rows after t: they repeat the present and are not returned
        frames = frames + [frames[-1]] * HORIZON
        mi, mm = nearest_tokens(self._tokens, world.ego_pose[:2], self.map_config)
        n = len(frames)
        td = TensorDict({"agents": torch.as_tensor(np.stack([f[0] for f in frames])),
                         "agent_present": torch.as_tensor(np.stack([f[1] for f in frames])),
                         "map_index": torch.as_tensor(mi).expand(n, -1),
                         "map_mask": torch.as_tensor(mm).expand(n, -1),
                         "signal_states": torch.as_tensor(np.asarray(world.signal_states, np.int64)).expand(n, -1)},
                        batch_size=[n])
        win = gather_windows(td, self.map_table, torch.tensor([HISTORY - 1]), self.window)
        return {k: win[k][0] for k in INPUT_KEYS}

    def specs(self) -> dict[str, tuple[tuple[int, ...], torch.dtype]]:
        """Shape and dtype of every input entry (for the environment's observation spec)."""
        n, k, p = self.window.agents, self.window.map_tokens, self.map_config.points
        return {"hist": ((n, HISTORY, 7), torch.float32), "size": ((n, 2), torch.float32),
                "kind": ((n,), torch.int64), "valid": ((n,), torch.bool), "map_pts": ((k, p, 2), torch.float32),
                "map_type": ((k,), torch.int64), "map_signal": ((k,), torch.int64), "map_mask": ((k,), torch.bool)}


__all__ = ["INPUT_KEYS", "WorldModelInputs"]
