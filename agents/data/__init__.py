"""Recorded driving datasets: seeded collection of transitions with scene tracks and map tokens.

``collect`` drives a task with a driver (optionally with injected action noise) and writes a
torchrl-loadable memmap TensorDict; ``load_dataset`` verifies the checksums and loads one or several.
"""

from agents.data.scene import MAX_AGENTS, AGENT_FEATURES, MapTokens, TokenType, build_map_tokens
from agents.data.store import Dataset, DatasetError, load_dataset

__all__ = ["AGENT_FEATURES", "MAX_AGENTS", "Dataset", "DatasetError", "MapTokens", "TokenType",
           "build_map_tokens", "load_dataset"]
