"""Pedestrian-intention sources for the policy's observation: the latch, the names, a recogniser run."""

from __future__ import annotations

import numpy as np
import pytest

from agents.rl.intention import INTENTION_SOURCES, IntentionEstimate, LatchedIntention, make_intention


class Scripted:
    """Returns the given estimates one after another."""

    def __init__(self, estimates):
        self.estimates = list(estimates)
        self.resets = 0

    def reset(self, env) -> None:
        self.resets += 1

    def estimate(self, env) -> IntentionEstimate:
        return self.estimates.pop(0)


def est(names, pick, yld):
    n = len(names)
    return IntentionEstimate(tuple(names), np.arange(n, dtype=float), np.zeros(n), np.array(pick, float),
                             np.array(yld, float))


def test_latch_holds_each_pedestrians_peak_until_reset():
    src = Scripted([est(["a", "b"], [0.9, 0.1], [0.0, 0.4]), est(["b", "a"], [0.2, 0.05], [0.1, 0.7]),
                    est(["c"], [0.3], [0.0]), est(["a"], [0.1], [0.0])])
    latch = LatchedIntention(src)
    latch.reset(None)
    first = latch.estimate(None)
    assert first.p_pickup.tolist() == [0.9, 0.1] and first.p_yield.tolist() == [0.0, 0.4]
    second = latch.estimate(None)  # order and values change: each name keeps its own peak
    assert second.names == ("b", "a") and second.p_pickup.tolist() == [0.2, 0.9]
    assert second.p_yield.tolist() == [0.4, 0.7] and second.s.tolist() == [0.0, 1.0]
    assert latch.estimate(None).p_pickup.tolist() == [0.3]  # a newcomer starts from its own estimate
    latch.reset(None)
    assert src.resets == 2 and latch.estimate(None).p_pickup.tolist() == [0.1]  # a new episode forgets


def test_unknown_source_is_named():
    with pytest.raises(ValueError, match="psychic"):
        make_intention("psychic")
    assert set(INTENTION_SOURCES) == {"ground_truth", "recognised", "recognised_latched"}


def test_recognised_latched_runs_in_the_bus_stop_scenario():
    import torch

    import tasks
    from agents.rl.envs import INTENT_ROWS, intention_rows

    torch.set_num_threads(1)
    env = tasks.load("bus_stop_pickup", seed=3)
    env.reset()
    src = make_intention("recognised_latched")
    src.reset(env)
    peaks = []
    for _ in range(60):
        rows = intention_rows(env.task, src.estimate(env))
        assert rows.shape == (INTENT_ROWS, 5) and bool(torch.isfinite(rows).all())
        assert bool(((rows[:, 3:] >= 0) & (rows[:, 3:] <= 1)).all())
        peaks.append(src._peak.copy())
        env.step(np.array([0.3, 0.0, 0.0]))
    for before, after in zip(peaks, peaks[1:]):  # never below an earlier peak
        assert all(after[k][0] >= v[0] and after[k][1] >= v[1] for k, v in before.items())


def test_every_door_names_a_bad_intention_source_the_same_way():
    from agents.data.collect import CollectConfig
    from agents.drivers.base import parse_policy_spec
    from agents.scripts.config import TrainConfig

    doors = [lambda: make_intention("psychic"), lambda: parse_policy_spec("policy+psychic:x.pt"),
             lambda: CollectConfig("crosswalk_yield", intention="psychic"),
             lambda: TrainConfig(intention_obs="psychic")]
    for door in doors:
        with pytest.raises(ValueError, match="unknown intention source 'psychic'; valid: ground_truth"):
            door()
