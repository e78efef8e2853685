"""Recorded expert datasets as replay transitions: what a SAC update batch mixes in with ``demo_ratio``.

A critic trained only on the agent's first few thousand frames has never seen a good state, so a cloned
actor that follows it drifts away from the expert (SACfD, RLPD: replay the demonstrations next to the
agent's own experience). A dataset row t (:mod:`agents.data.collect`) is one control step: the observation
and scene the driver acted on, the action it executed (noise included, so noisy sets hold recoveries),
and what that step returned (reward terms, done flags). The next observation is row t + 1 of the same
episode: same dataset, episode seed and episode number, step + 1. So a transition is (row t, row t + 1):

* an episode's terminated last row (completed, deviated) is kept; its next observation is its own (a
  terminal step's next value is never bootstrapped);
* a row without a recorded next one (a truncated last row: timeout, blocked, the recording's step cap;
  or an episode cut short by a subset) is dropped, not faked;
* a collision ends a training episode (``EpisodeConfig.end_on_collision``) but not a recorded one: its
  row is made terminated and the rest of that episode dropped. Datasets record reward terms, not
  infractions, so a collision step is read from ``r_b``: a collision costs at least
  ``RewardConfig.collision`` there, more than every other part of ``r_b`` together but a deviation
  (which ends the recording anyway);
* the reward is the training environment's under the run's ``reward_without``: the recorded total, or
  the sum of the kept terms (a dropped term is 0 in the environment, :meth:`RewardConfig.without`).

Keys, shapes and dtypes are those the collector's batches have (:func:`transition_keys`); the world-model
critic's inputs under ``"wm"`` are gathered as :class:`agents.rl.world_inputs.WorldModelInputs` builds
them online (at an episode's start the history repeats its first snapshot).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence

import torch
from tensordict import NestedKey, TensorDict

from agents.data.store import Dataset
from agents.rl.reward import TERM_NAMES, RewardConfig

#: ``r_b`` at or below this marks a collision step (see the module docstring)
COLLISION_R_B = -0.5 * RewardConfig().collision
#: windows gathered at a time for the world-model inputs (each reads 40 rows of scene)
_CHUNK = 1024


def transition_keys(obs_keys: Sequence[str], world_model: bool = False) -> list[NestedKey]:
    """The entries of a replay transition the loss reads: what an expert batch holds and what the agent's
    batch is cut to before the two are concatenated (the collector's other entries, such as the policy's
    ``loc``/``scale``, trajectory ids or reward terms, cannot come from a dataset and are not read)."""
    keys: list[NestedKey] = [*obs_keys, "action"]
    keys += [("next", k) for k in obs_keys]
    keys += [("next", k) for k in ("reward", "done", "terminated", "truncated")]
    if world_model:
        from agents.rl.world_inputs import INPUT_KEYS

        keys += [("wm", k) for k in INPUT_KEYS]
    return keys


def dataset_fingerprint(paths: Sequence[str], ds: Dataset) -> dict[str, object]:
    """What identifies the loaded datasets (their manifests name every file's sha256): a resumed run
    compares it with its checkpoint's so it never goes on with other data than it started with."""
    blob = json.dumps([dict(m) for m in ds.manifests], sort_keys=True, default=str).encode()
    return {"datasets": [str(p) for p in paths], "transitions": int(ds.transitions.batch_size[0]),
            "manifest_sha256": hashlib.sha256(blob).hexdigest()}


def _episode_layout(tr: TensorDict) -> tuple[torch.Tensor, torch.Tensor]:
    """``(has_next, first)``: whether row t + 1 is the next step of row t's episode, and the first row of
    the run of consecutive steps that row t belongs to."""
    n = tr.batch_size[0]
    ep = tr["episode"].long()
    key = torch.stack([tr.get("dataset", torch.zeros_like(ep)).long(), tr["episode_seed"].long(), ep], -1)
    step = tr["step"].long()
    has_next = torch.zeros(n, dtype=torch.bool)
    if n > 1:
        has_next[:-1] = (key[1:] == key[:-1]).all(-1) & (step[1:] == step[:-1] + 1)
    starts = torch.ones(n, dtype=torch.bool)
    starts[1:] = ~has_next[:-1]
    first = torch.cummax(torch.where(starts, torch.arange(n), torch.zeros(n, dtype=torch.long)), 0).values
    return has_next, first


def _observations(tr: TensorDict, key: str, rows: torch.Tensor, bev_pool: int) -> torch.Tensor:
    """An observation as the environment hands it out (the BEV pooled to uint8 with ``bev_pool > 1``)."""
    x = tr["observation", key][rows]
    if key == "bev" and bev_pool > 1:
        from agents.rl.envs import pool_bev

        return torch.stack([pool_bev(b.float(), bev_pool) for b in x]) if len(x) else \
            torch.zeros((0, x.shape[1], x.shape[2] // bev_pool, x.shape[3] // bev_pool), dtype=torch.uint8)
    return x.float()


def _world_model_inputs(tr: TensorDict, map_table: TensorDict, rows: torch.Tensor,
                        first: torch.Tensor) -> dict[str, torch.Tensor]:
    """``("wm", k)`` of ``rows``: the window :class:`WorldModelInputs` gives at that step, history rows
    before the episode's first one repeating it, the future (read by the gatherer, never returned)
    repeating the present."""
    from agents.rl.world_inputs import INPUT_KEYS
    from agents.world_model.data import HISTORY, HORIZON, WindowConfig, gather_windows

    scene = ("agents", "agent_present", "map_index", "map_mask", "signal_states")
    out: dict[str, list[torch.Tensor]] = {k: [] for k in INPUT_KEYS}
    for lo in range(0, len(rows), _CHUNK):
        r = rows[lo:lo + _CHUNK]
        past = torch.maximum(r[:, None] + torch.arange(-(HISTORY - 1), 1)[None, :], first[r][:, None])
        idx = torch.cat([past, r[:, None].expand(-1, HORIZON)], 1).reshape(-1)
        td = TensorDict({k: tr[k][idx] for k in scene}, batch_size=[len(idx)])
        win = gather_windows(td, map_table, torch.arange(len(r)) * (HISTORY + HORIZON) + HISTORY - 1,
                             WindowConfig())
        for k in INPUT_KEYS:
            out[k].append(win[k])
    return {k: torch.cat(v) for k, v in out.items()}


def expert_transitions(ds: Dataset, obs_keys: Sequence[str], reward_without: Sequence[str] = (),
                       bev_pool: int = 1, world_model: bool = False, end_on_collision: bool = True) -> TensorDict:
    """The transitions of loaded datasets (rules in the module docstring) with :func:`transition_keys`."""
    from dataclasses import asdict

    from agents.data.scene import MapConfig

    tr = ds.transitions
    names = [str(m.get("task", "?")) for m in ds.manifests]
    missing = [k for k in obs_keys if ("observation", k) not in tr.keys(include_nested=True)]
    if missing:
        raise ValueError(f"expert datasets of {names} lack the observations {missing} the policy reads")
    if ("reward", "reward") not in tr.keys(include_nested=True):
        raise ValueError(f"expert datasets of {names} hold no reward terms (recorded with reward off)")
    bad = [t for t in reward_without if t not in TERM_NAMES]
    if bad:
        raise ValueError(f"unknown reward terms {bad}; terms: {TERM_NAMES}")
    if world_model:
        maps = {json.dumps(m.get("map"), sort_keys=True) for m in ds.manifests}
        if maps != {json.dumps(asdict(MapConfig()), sort_keys=True)}:
            raise ValueError(f"expert datasets cut the map with {sorted(maps)}; the world-model critic's "
                             f"online inputs use {asdict(MapConfig())}")
    has_next, first = _episode_layout(tr)
    terminated = tr["terminated"].reshape(-1).bool()
    crash = (tr["reward", "r_b"].reshape(-1) <= COLLISION_R_B) & ~terminated if end_on_collision else \
        torch.zeros_like(terminated)
    # rows after a collision of their episode: the training environment had ended it there
    seen = torch.cumsum(crash.long(), 0)
    after_crash = (seen - crash.long() - (seen[first] - crash[first].long())) > 0
    terminal = terminated | crash
    keep = (has_next | terminal) & ~after_crash
    if world_model:  # a run that starts mid-episode (a cut subset) has no full history for its first rows
        from agents.world_model.data import HISTORY

        t = torch.arange(len(keep))
        keep &= (tr["step"].long()[first] == 0) | (t - first >= HISTORY - 1)
    rows = keep.nonzero().flatten()
    nxt = torch.where(has_next[rows], rows + 1, rows)
    if reward_without:
        kept = [t for t in TERM_NAMES if t not in reward_without]
        reward = sum((tr["reward", t][rows].double() for t in kept), torch.zeros(len(rows), dtype=torch.float64))
    else:
        reward = tr["reward", "reward"][rows].double()
    n = len(rows)
    flag = terminal[rows].reshape(n, 1)
    out = TensorDict({k: _observations(tr, k, rows, bev_pool) for k in obs_keys}, batch_size=[n])
    out["action"] = tr["action"][rows].float()
    nxt_td = TensorDict({k: _observations(tr, k, nxt, bev_pool) for k in obs_keys}, batch_size=[n])
    nxt_td["reward"] = reward.float().reshape(n, 1)
    nxt_td["done"] = flag.clone()
    nxt_td["terminated"] = flag.clone()
    nxt_td["truncated"] = torch.zeros(n, 1, dtype=torch.bool)
    out["next"] = nxt_td
    if world_model:
        out["wm"] = TensorDict(_world_model_inputs(tr, ds.map, rows, first), batch_size=[n])
    return out


__all__ = ["COLLISION_R_B", "dataset_fingerprint", "expert_transitions", "transition_keys"]
