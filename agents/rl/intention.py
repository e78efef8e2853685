"""Pedestrian intentions for the r_h reward term: who asks the bus to stop for them, who asks it to yield.

Two sources with one interface (``reset(env)``, ``estimate(env) -> IntentionEstimate``):

* :class:`GroundTruthIntention` reads the scenarios' scripts (a hailer who still wants this bus, a
  pedestrian waving a yield request at or on the crosswalk, or crossing on it);
* :class:`RecognisedIntention` runs the project's HGNN-MSTF recogniser on the bus's three-view skeleton
  observations over the last 4 s, combined with where each pedestrian stands (``agents.recognition.intent``),
  as the paper's section 3.2.1 does; nothing of the scripts is read.
* :class:`LatchedIntention` (``recognised_latched``) holds each pedestrian's highest recognised P(pickup)
  and P(yield) of the episode: a request, once seen, stands (a hailer waves for a few seconds, then
  waits; the recogniser's probability drops between waves, and a policy without memory would forget
  the request it slowed down for). It reads nothing the recogniser does not.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class IntentionEstimate:
    """Per pedestrian: route (s, d) of where they stand and P(pickup request), P(yield request)."""

    names: tuple[str, ...]
    s: np.ndarray
    d: np.ndarray
    p_pickup: np.ndarray
    p_yield: np.ndarray

    @staticmethod
    def empty() -> IntentionEstimate:
        z = np.zeros(0)
        return IntentionEstimate((), z, z, z, z)


_TRUTH_CACHE: dict[int, tuple[object, dict]] = {}
#: the scenarios whose ground truth the learning stack reads: the bus stop's passengers and the
#: crosswalk's walkers (the left turn's and the narrow road's cost as much per step and nobody reads them)
TRUTH_SCENARIOS = ("bus_stop", "crosswalk")


def scenario_truth(task, world) -> dict:
    """``task.ground_truth(world)`` restricted to TRUTH_SCENARIOS, computed once per snapshot (several
    readers share a step)."""
    if not hasattr(task, "ground_truth"):
        return {}
    hit = _TRUTH_CACHE.get(id(task))
    if hit is not None and hit[0] is world:
        return hit[1]
    scenarios = getattr(task, "scenarios", None)
    if scenarios is None:
        out = {k: v for k, v in task.ground_truth(world).items() if k in TRUTH_SCENARIOS}
    else:
        out = {sc.name: sc.ground_truth(task, world) for sc in scenarios if sc.name in TRUTH_SCENARIOS}
    _TRUTH_CACHE[id(task)] = (world, out)
    return out


class GroundTruthIntention:
    """Intentions from the scenario scripts (privileged: for the reward, never for a policy)."""

    def __init__(self, range_m: float = 8.0):
        self.range_m = float(range_m)

    def reset(self, env) -> None:
        """Nothing to reset: the scripts hold the intentions."""

    def estimate(self, env) -> IntentionEstimate:
        task = env.task
        gt = scenario_truth(task, task.world)
        names, s, d, pick, yld = [], [], [], [], []
        for person in gt.get("bus_stop", {}).get("people", ()):
            names.append(person["name"])
            s.append(person["s"])
            d.append(person["d"])
            pick.append(float(person["intends_to_board"] and person["requesting"]))
            yld.append(0.0)
        cw = gt.get("crosswalk", {})
        half = float(cw.get("path_half_width_m", 0.0))
        for ped in cw.get("pedestrians", ()):
            names.append(ped["name"])
            s.append(ped["s"])
            d.append(ped["d"])
            pick.append(0.0)
            # the crosswalk monitor's conflict: a wave on the crosswalk or at its kerb, or someone on the
            # crosswalk in the bus's path (one crossing the far lanes asks nothing of the bus)
            in_path = abs(ped["d"] - task.world.route_d) <= half
            yld.append(float((ped["waving"] and (ped["on_crosswalk"] or ped["at_kerb"]))
                             or (ped["on_crosswalk"] and in_path)))
        if not names:
            return IntentionEstimate.empty()
        return IntentionEstimate(tuple(names), np.array(s), np.array(d), np.array(pick), np.array(yld))


class RecognisedIntention:
    """HGNN-MSTF intentions of the pedestrians within ``view_range_m`` of the bus (others: none)."""

    def __init__(self, range_m: float = 8.0, view_range_m: float = 40.0, checkpoint=None):
        from agents.recognition.intent import PedestrianIntent
        from agents.recognition.window import SkeletonHistory

        self.range_m = float(range_m)
        self.view_range_m = float(view_range_m)
        self._checkpoint = checkpoint
        self._intent: PedestrianIntent | None = None
        self._history = SkeletonHistory(frames=40)
        self._view = None

    def reset(self, env) -> None:
        from agents.recognition.intent import PedestrianIntent
        from unicve_sim.sensors.skeleton_view import SkeletonView

        task = env.task
        peds = list(getattr(task, "pedestrians", ()))
        self._peds = peds
        self._view = SkeletonView(peds) if peds else None
        if self._intent is None and peds:
            self._intent = PedestrianIntent(net=task.network, checkpoint=self._checkpoint)
        self._history.clear()

    def estimate(self, env) -> IntentionEstimate:
        from agents.recognition.intent import Intention
        from unicve_sim.sensors.skeleton_view import world_from_ego

        if self._view is None:
            return IntentionEstimate.empty()
        task = env.task
        w = task.world
        obs = self._view.observe(env.physics, w.ego_pose)
        self._history.push(obs, world_from_ego(w.ego_pose))
        xy = np.array([p.position() for p in self._peds])
        near = np.flatnonzero(np.hypot(*(xy - w.ego_pose[None, :2]).T) <= self.view_range_m)
        n = len(self._peds)
        pick, yld = np.zeros(n), np.zeros(n)
        f = task.route.project(xy)
        if len(near):
            j3, uv, vis, _ = self._history.windows()
            est = self._intent.infer(j3[near], uv[near], vis[near], xy[near])
            pick[near] = est.intention[:, Intention.PICKUP_REQUEST]
            yld[near] = est.intention[:, Intention.YIELD_REQUEST]
        return IntentionEstimate(tuple(p.name for p in self._peds), np.atleast_1d(f.s), np.atleast_1d(f.d),
                                 pick, yld)


class LatchedIntention:
    """Each pedestrian's highest P(pickup) and P(yield) of ``source`` since the episode began."""

    def __init__(self, source):
        self.source = source
        self._peak: dict[str, tuple[float, float]] = {}

    def reset(self, env) -> None:
        self.source.reset(env)
        self._peak.clear()

    def estimate(self, env) -> IntentionEstimate:
        est = self.source.estimate(env)
        pick, yld = est.p_pickup.copy(), est.p_yield.copy()
        for i, name in enumerate(est.names):
            pk, py = self._peak.get(name, (0.0, 0.0))
            pick[i], yld[i] = max(pk, pick[i]), max(py, yld[i])
            self._peak[name] = (float(pick[i]), float(yld[i]))
        return IntentionEstimate(est.names, est.s, est.d, pick, yld)


INTENTION_SOURCES = ("ground_truth", "recognised", "recognised_latched")


def check_intention_source(name: object, what: str) -> None:
    """A ValueError naming ``what`` and the bad value unless ``name`` is one of ``INTENTION_SOURCES``."""
    if name not in INTENTION_SOURCES:
        raise ValueError(f"{what}: unknown intention source {name!r}; valid: {', '.join(INTENTION_SOURCES)}")


def make_intention(name: str, range_m: float = 8.0):
    if name == "ground_truth":
        return GroundTruthIntention(range_m)
    if name == "recognised":
        return RecognisedIntention(range_m)
    check_intention_source(name, "make_intention")
    return LatchedIntention(RecognisedIntention(range_m))


__all__ = [
    "INTENTION_SOURCES",
    "TRUTH_SCENARIOS",
    "GroundTruthIntention",
    "IntentionEstimate",
    "LatchedIntention",
    "RecognisedIntention",
    "make_intention",
    "scenario_truth",
]
