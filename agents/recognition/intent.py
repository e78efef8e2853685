"""Context-dependent pedestrian intention: the recognised action combined with where it happens.

Paper section 3.2.1: the action recogniser gives mu(b | s), the position and the map give
mu(pos in R), and the intention is read from their joint distribution, e.g. a wave at the kerb of a bus
stop is a pickup request, the same wave on a crosswalk asks the bus to yield. Here

    P(intention) = sum_b sum_R mu(b | s) mu(pos in R) T[b, R, intention]

with the action and position estimates taken as independent, ``mu(b | s)`` from HGNN-MSTF (the shipped
checkpoint by default), ``mu(pos in R)`` from ``RegionMap`` with Gaussian position uncertainty, and
``T`` the intention table below (each (b, R) row a distribution over intentions).

Default table, by region:

- bus stop (its platform and 1 m around it): either wave (hail or palm-out) -> pickup request;
  anything else -> none (waiting passengers who do not wave);
- crosswalk and carriageway: either wave -> yield request; crossing, running across or walking there
  -> yield request (the pedestrian is claiming the road); standing, looking around or on the phone
  there -> half yield request, half none;
- sidewalk away from a stop: a hail -> half pickup request, half none (the bus may not stop there);
  a palm-out wave -> half yield request, half none; anything else -> none;
- elsewhere: none.
"""

from __future__ import annotations

import dataclasses
import enum
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.nn import functional as F

from agents.recognition.data import build_inputs
from agents.recognition.inference import TracedRecogniser
from agents.recognition.regions import REGION_NAMES, Region, RegionMap
from unicve_sim.behaviours.motions import Behaviour
from unicve_sim.road.network import RoadNetwork
from unicve_sim.validation import check_fields


class Intention(enum.IntEnum):
    PICKUP_REQUEST = 0
    YIELD_REQUEST = 1
    NONE = 2


INTENTION_NAMES: tuple[str, ...] = tuple(i.name.lower() for i in Intention)
WAVES = (Behaviour.WAVE_HAIL, Behaviour.WAVE_YIELD)
CROSSING = (Behaviour.CROSS_WALK, Behaviour.RUN_CROSS, Behaviour.WALK)
STATIONARY = (Behaviour.STAND, Behaviour.LOOK_AROUND, Behaviour.PHONE)


def default_checkpoint() -> Path:
    """The shipped HGNN-MSTF checkpoint (``assets/recognition/hgnn_mstf.pt``)."""
    import assets

    return Path(assets.__file__).resolve().parent / "recognition" / "hgnn_mstf.pt"


def default_table() -> np.ndarray:
    """(8 actions, 5 regions, 3 intentions) table of the module docstring."""
    t = np.zeros((len(Behaviour), len(Region), len(Intention)))
    t[..., Intention.NONE] = 1.0

    def put(b, r, pickup=0.0, yield_=0.0):
        t[b, r] = (pickup, yield_, 1.0 - pickup - yield_)

    for b in WAVES:
        put(b, Region.BUS_STOP, pickup=1.0)
        put(b, Region.CROSSWALK, yield_=1.0)
        put(b, Region.ROAD, yield_=1.0)
    put(Behaviour.WAVE_HAIL, Region.SIDEWALK, pickup=0.5)
    put(Behaviour.WAVE_YIELD, Region.SIDEWALK, yield_=0.5)
    for r in (Region.CROSSWALK, Region.ROAD):
        for b in CROSSING:
            put(b, r, yield_=1.0)
        for b in STATIONARY:
            put(b, r, yield_=0.5)
    return t


@dataclasses.dataclass(frozen=True)
class IntentConfig:
    """``position_sigma`` (m): std of the detected position; ``grid``: points per axis for mu(pos in R);
    ``stop_margin`` (m): how far around a bus stop platform still counts as the stop."""

    position_sigma: float = 0.3
    grid: int = 5
    stop_margin: float = 1.0

    def __post_init__(self) -> None:
        check_fields(self)
        if not (np.isfinite(self.position_sigma) and self.position_sigma >= 0):
            raise ValueError(f"position_sigma must be a non-negative number, got {self.position_sigma!r}")
        if not (isinstance(self.grid, int) and self.grid >= 1):
            raise ValueError(f"grid must be a positive int, got {self.grid!r}")
        if not (np.isfinite(self.stop_margin) and self.stop_margin >= 0):
            raise ValueError(f"stop_margin must be a non-negative number, got {self.stop_margin!r}")


@dataclasses.dataclass(frozen=True)
class IntentEstimate:
    """Per pedestrian (leading axis P): distributions over actions, regions, intentions, and their joint."""

    action: np.ndarray  # (P, 8) mu(b | s)
    region: np.ndarray  # (P, 5) mu(pos in R)
    joint: np.ndarray  # (P, 8, 5) mu(b, pos in R)
    intention: np.ndarray  # (P, 3) P(intention)

    @property
    def most_likely(self) -> np.ndarray:
        """(P,) ``Intention`` with the highest probability."""
        return self.intention.argmax(axis=1)

    def describe(self, i: int = 0) -> dict[str, Any]:
        """A readable summary of pedestrian ``i``."""
        b = int(self.action[i].argmax())
        r = int(self.region[i].argmax())
        k = int(self.intention[i].argmax())
        return {"action": Behaviour(b).name.lower(), "action_p": float(self.action[i, b]),
                "region": REGION_NAMES[r], "region_p": float(self.region[i, r]),
                "joint_p": float(self.joint[i, b, r]), "intention": INTENTION_NAMES[k],
                "intention_p": float(self.intention[i, k])}


def combine(action: np.ndarray, region: np.ndarray, table: np.ndarray | None = None) -> IntentEstimate:
    """Joint action-region distribution and intention probabilities (the formula of the module docstring)."""
    a = np.atleast_2d(np.asarray(action, dtype=float))
    r = np.atleast_2d(np.asarray(region, dtype=float))
    t = default_table() if table is None else np.asarray(table, dtype=float)
    if a.shape[1] != len(Behaviour) or r.shape[1] != len(Region) or a.shape[0] != r.shape[0]:
        raise ValueError(f"action must be (P, {len(Behaviour)}) and region (P, {len(Region)}), got "
                         f"{a.shape} and {r.shape}")
    if t.shape != (len(Behaviour), len(Region), len(Intention)):
        raise ValueError(f"table must be ({len(Behaviour)}, {len(Region)}, {len(Intention)}), got {t.shape}")
    for name, arr in (("action", a), ("region", r)):
        if not np.all(np.isfinite(arr)) or np.any(arr < 0) or not np.allclose(arr.sum(1), 1.0, atol=1e-4):
            raise ValueError(f"{name} rows must be probability distributions, got {arr!r}")
    if np.any(t < 0) or not np.allclose(t.sum(-1), 1.0):
        raise ValueError("each table row T[b, R] must be a distribution over intentions")
    joint = a[:, :, None] * r[:, None, :]
    return IntentEstimate(action=a, region=r, joint=joint, intention=np.einsum("pbr,bri->pi", joint, t))


class PedestrianIntent:
    """Action recogniser + map regions -> intention of each pedestrian (CPU; a few ms per pedestrian).

    ``infer(joints3d, views2d, visible, xy)`` takes windows in the dataset's format (one or a batch of
    P pedestrians; ``agents.recognition.window.SkeletonHistory`` makes them from a scene's skeleton
    observable) and the pedestrians' world positions. ``threads`` sets torch's process-wide thread count
    (1 by default: several threads on a small window only add synchronisation, badly so on shared cores);
    None leaves it alone. ``traced`` runs the recogniser as frozen TorchScript graphs
    (``agents.recognition.inference``), about twice as fast on one window.
    """

    def __init__(self, net: RoadNetwork | None = None, checkpoint: str | Path | None = None,
                 config: IntentConfig = IntentConfig(), table: np.ndarray | None = None, threads: int | None = 1,
                 traced: bool = True):
        from agents.recognition.train import load_bundle
        from unicve_sim.road import build_town

        if threads is not None:
            torch.set_num_threads(threads)
        self.config = config
        self.regions = RegionMap(net if net is not None else build_town(), grid=config.grid,
                                 stop_margin=config.stop_margin)
        self.model, self.input_config, bundle = load_bundle(checkpoint or default_checkpoint())
        self._forward = TracedRecogniser(self.model) if traced else self.model
        self.classes = list(bundle["classes"])
        if self.classes != [b.name.lower() for b in Behaviour]:
            raise ValueError(f"checkpoint classes {self.classes} are not the Behaviour classes")
        self.table = default_table() if table is None else np.asarray(table, dtype=float)
        combine(np.full((1, len(Behaviour)), 1 / len(Behaviour)), np.full((1, len(Region)), 1 / len(Region)),
                self.table)  # validates the table once

    @torch.inference_mode()
    def action_probabilities(self, joints3d: np.ndarray, views2d: np.ndarray, visible: np.ndarray) -> np.ndarray:
        """(P, 8) mu(b | s) of windows ``joints3d`` (P, T, 25, 3), ``views2d`` (P, 3, T, 25, 2), ``visible``."""
        j3 = np.asarray(joints3d)
        single = j3.ndim == 3
        if single:
            j3, views2d, visible = j3[None], np.asarray(views2d)[None], np.asarray(visible)[None]
        x, m = (torch.from_numpy(a) for a in build_inputs(j3, views2d, visible, self.input_config))
        # pedestrians seen by the same cameras run as one batch: the traced graphs are kept per batch shape
        # and per-view counts, so pattern-uniform batches keep their number small
        seen = (m.amax(dim=(2, 3)) > 0).numpy()
        out = np.zeros((len(m), len(self.classes)))
        for pattern in np.unique(seen, axis=0):
            rows = torch.as_tensor(np.flatnonzero(np.all(seen == pattern, axis=1)))
            out[rows.numpy()] = F.softmax(self._forward(x[rows], m[rows]), dim=1).numpy()
        return out

    def region_probabilities(self, xy: np.ndarray) -> np.ndarray:
        """(P, 5) mu(pos in R) of world positions ``xy`` (P, 2)."""
        return self.regions.probabilities(xy, self.config.position_sigma)

    def infer(self, joints3d: np.ndarray, views2d: np.ndarray, visible: np.ndarray, xy: np.ndarray
              ) -> IntentEstimate:
        return combine(self.action_probabilities(joints3d, views2d, visible), self.region_probabilities(xy),
                       self.table)

    def infer_actions(self, action: np.ndarray, xy: np.ndarray) -> IntentEstimate:
        """Intention from given action distributions (e.g. another recogniser's) and positions."""
        return combine(action, self.region_probabilities(xy), self.table)

    def timing(self, joints3d: np.ndarray, views2d: np.ndarray, visible: np.ndarray, xy: np.ndarray,
               repeats: int = 50, clock: str = "cpu") -> float:
        """Median seconds of ``infer`` on these inputs (CPU time of the thread by default; see
        ``agents.recognition.evaluate.median_time``)."""
        from agents.recognition.evaluate import median_time

        return median_time(lambda: self.infer(joints3d, views2d, visible, xy), repeats, clock)

