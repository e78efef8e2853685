"""A deliberately bad driver: full throttle, no steering, no brakes. It shows what the metrics punish."""

from __future__ import annotations

import numpy as np


class FullThrottleDriver:
    def reset(self, env) -> None:
        pass

    def act(self, timestep) -> np.ndarray:
        return np.array([1.0, 0.0, 0.0])
