"""The full passenger route: the five scenarios in the paper's order on one map."""

from __future__ import annotations

import unittest

import numpy as np
import pytest
from dm_env import test_utils

import tasks
from agents.drivers import make_driver
from tasks.bus_route import PLACEMENT, _check_placement, route_spans
from unicve_sim.metrics import InfractionType
from unicve_sim.road import build_town, bus_route
from unicve_sim.runner import run_episode

PAPER_ORDER = ["left_turn", "bus_stop", "narrow_road", "crosswalk", "overtake"]


def test_scenarios_in_the_paper_order_without_overlap():
    _check_placement()
    spans = route_spans(bus_route(build_town(0)))
    assert [s[0] for s in spans] == PAPER_ORDER == [p[0] for p in PLACEMENT]
    assert all(a < b for _, _, a, b in spans)
    assert 1500 <= bus_route(build_town(0)).length <= 3000


class TestBusRouteConformance(test_utils.EnvironmentTestMixin, unittest.TestCase):
    def make_object_under_test(self):
        return tasks.load("bus_route", seed=0)

    def make_action_sequence(self):
        for k in range(15):
            yield np.array([0.6, 0.0, 0.1 * np.sin(k)])


def _collisions(result) -> int:
    return sum(n for t, n in result.infractions.items() if t.value.startswith("collision"))


def test_expert_on_the_route(full):
    """Short: 70 s into the first scenario (the left turn) without infractions; full: the whole route,
    3 seeds, RC 100 and DS >= 90."""
    seeds = (0, 1, 2) if full else (0,)
    for seed in seeds:
        env = tasks.load("bus_route", seed=seed)
        run = run_episode(env, make_driver("expert"), max_steps=None if full else 700)
        r = run.record.result
        assert _collisions(r) == 0
        assert r.infractions.get(InfractionType.RED_LIGHT, 0) == 0
        scen = run.record.meta["scenarios"]
        assert list(scen) == PAPER_ORDER
        if full:
            assert r.status.value == "completed" and r.route_completion == pytest.approx(100.0)
            assert r.driving_score >= 90.0
        else:
            # 70 s in: on the way through the left turn, nothing charged so far
            assert scen["left_turn"]["route_completion"] > 30.0
            assert scen["left_turn"]["infraction_penalty"] == pytest.approx(1.0)
        env.close()
