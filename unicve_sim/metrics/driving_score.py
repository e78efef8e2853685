"""CARLA leaderboard 1.0 scoring: infraction penalty, driving score, per-route result, set summary.

Mirrors ``leaderboard/utils/statistics_manager.py`` (branch leaderboard-1.0). Per route
(``compute_route_statistics``): penalty = prod_i p_i^n_i x (1 - outside-lanes fraction), DS = RC x
penalty. For a set of routes (``compute_global_statistics``): RC, penalty and DS are means over routes
(the DS is not mean RC x mean penalty), their spread is the sample standard deviation (N - 1; NaN for
one route), and infractions per km are, per type, the sum over routes of count / km driven on that
route, km = RC/100 x route length, routes with RC 0 left out (the bus has not moved).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from unicve_sim.metrics.infractions import EXTENSION_PENALTY, LB1_PENALTY, InfractionType


class RouteStatus(str, enum.Enum):
    """How a route ended. LB1.0 does not end a route on a collision: the bus drives on."""

    RUNNING = "running"
    COMPLETED = "completed"
    TIMEOUT = "timeout"
    BLOCKED = "blocked"
    DEVIATED = "deviated"
    STOPPED = "stopped"  # ended by the task for its own reason (e.g. an episode step limit)


def _check_counts(counts: Mapping[InfractionType | str, int]) -> dict[InfractionType, int]:
    out: dict[InfractionType, int] = {}
    for key, n in counts.items():
        t = InfractionType.parse(key)
        if isinstance(n, bool) or int(n) != n or n < 0:
            raise ValueError(f"infraction count for {t.value} must be a non-negative integer, got {n!r}")
        out[t] = out.get(t, 0) + int(n)
    return out


def _check_fraction(name: str, value: float) -> float:
    v = float(value)
    if not (0.0 <= v <= 1.0):  # also rejects NaN
        raise ValueError(f"{name} must be in [0, 1], got {value!r}")
    return v


def _check_coefficients(coefficients: Mapping[InfractionType | str, float]) -> dict[InfractionType, float]:
    out = {}
    for key, p in coefficients.items():
        t = InfractionType.parse(key)
        if t.is_event:
            raise ValueError(f"{t.value} is an event and takes no coefficient")
        pv = float(p)
        if not (0.0 < pv <= 1.0):
            raise ValueError(f"coefficient for {t.value} must be in (0, 1], got {p!r}")
        out[t] = pv
    return out


def infraction_penalty(counts: Mapping[InfractionType | str, int], off_route_fraction: float = 0.0) -> float:
    """Pure LB1.0 penalty: prod p^n over the LB1.0 types x (1 - off-route fraction).

    Extension types and events in ``counts`` are ignored here (see :func:`extended_penalty`).
    ``off_route_fraction`` is the route length advanced outside the route lanes over the route length
    advanced (OutsideRouteLanesTest's percentage / 100), in [0, 1].
    """
    c = _check_counts(counts)
    off = _check_fraction("off_route_fraction", off_route_fraction)
    p = 1.0
    for t, coef in LB1_PENALTY.items():
        p *= coef ** c.get(t, 0)
    return p * (1.0 - off)


def extended_penalty(
    counts: Mapping[InfractionType | str, int],
    off_route_fraction: float = 0.0,
    coefficients: Mapping[InfractionType | str, float] | None = None,
) -> float:
    """LB1.0 penalty times the extension coefficients (defaults: ``EXTENSION_PENALTY``).

    ``coefficients`` overrides individual extension (or LB1.0) coefficients for studies of their effect.
    """
    c = _check_counts(counts)
    table = {**LB1_PENALTY, **EXTENSION_PENALTY, **_check_coefficients(coefficients or {})}
    p = 1.0
    for t, coef in table.items():
        p *= coef ** c.get(t, 0)
    return p * (1.0 - _check_fraction("off_route_fraction", off_route_fraction))


def driving_score(route_completion: float, penalty: float) -> float:
    """DS = RC x penalty, RC in percent [0, 100], penalty in [0, 1]."""
    rc = float(route_completion)
    if not (0.0 <= rc <= 100.0):
        raise ValueError(f"route_completion must be in [0, 100], got {route_completion!r}")
    return rc * _check_fraction("penalty", penalty)


@dataclass(frozen=True)
class RouteResult:
    """The score of one route. Build it with :meth:`build` so the derived numbers agree."""

    route_completion: float
    infraction_penalty: float
    driving_score: float
    extended_penalty: float
    extended_driving_score: float
    infractions: Mapping[InfractionType, int]
    route_length_m: float
    duration_s: float
    status: RouteStatus
    off_route_fraction: float = 0.0
    distance_driven_m: float = 0.0
    name: str = ""
    extras: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        counts = {t: 0 for t in InfractionType}
        counts.update(_check_counts(self.infractions))
        object.__setattr__(self, "infractions", counts)
        object.__setattr__(self, "status", RouteStatus(self.status))
        object.__setattr__(self, "extras", dict(self.extras))
        if not (float(self.route_length_m) > 0.0 and math.isfinite(self.route_length_m)):
            raise ValueError(f"route_length_m must be positive and finite, got {self.route_length_m!r}")
        if not (float(self.duration_s) >= 0.0 and math.isfinite(self.duration_s)):
            raise ValueError(f"duration_s must be non-negative and finite, got {self.duration_s!r}")
        if not (float(self.distance_driven_m) >= 0.0 and math.isfinite(self.distance_driven_m)):
            raise ValueError(
                f"distance_driven_m must be non-negative and finite, got {self.distance_driven_m!r}"
            )
        ds = driving_score(self.route_completion, self.infraction_penalty)
        eds = driving_score(self.route_completion, self.extended_penalty)
        _check_fraction("off_route_fraction", self.off_route_fraction)
        if not math.isclose(ds, self.driving_score, rel_tol=1e-9, abs_tol=1e-9):
            raise ValueError(f"driving_score {self.driving_score!r} != RC x penalty = {ds!r}")
        if not math.isclose(eds, self.extended_driving_score, rel_tol=1e-9, abs_tol=1e-9):
            raise ValueError(
                f"extended_driving_score {self.extended_driving_score!r} != RC x extended = {eds!r}"
            )

    @classmethod
    def build(
        cls,
        route_completion: float,
        counts: Mapping[InfractionType | str, int],
        *,
        route_length_m: float,
        duration_s: float,
        status: RouteStatus | str,
        off_route_fraction: float = 0.0,
        distance_driven_m: float = 0.0,
        extension_coefficients: Mapping[InfractionType | str, float] | None = None,
        name: str = "",
        extras: Mapping[str, Any] | None = None,
    ) -> RouteResult:
        pen = infraction_penalty(counts, off_route_fraction)
        ext = extended_penalty(counts, off_route_fraction, extension_coefficients)
        return cls(
            route_completion=float(route_completion),
            infraction_penalty=pen,
            driving_score=driving_score(route_completion, pen),
            extended_penalty=ext,
            extended_driving_score=driving_score(route_completion, ext),
            infractions=dict(counts),
            route_length_m=float(route_length_m),
            duration_s=float(duration_s),
            status=RouteStatus(status),
            off_route_fraction=float(off_route_fraction),
            distance_driven_m=float(distance_driven_m),
            name=name,
            extras=extras or {},
        )

    @property
    def km_driven(self) -> float:
        """Distance driven along the route, RC/100 x route length, in km (0 at RC 0)."""
        return self.route_completion / 100.0 * self.route_length_m / 1000.0

    @property
    def penalised_count(self) -> int:
        """Number of infractions that carry a coefficient (LB1.0 and extensions), events excluded."""
        return sum(n for t, n in self.infractions.items() if not t.is_event)

    @property
    def infractions_per_km(self) -> float:
        """Penalised infractions / (RC/100 x route km); 0 at RC 0 (the leaderboard leaves such routes out)."""
        km = self.km_driven
        return self.penalised_count / km if km > 0 else 0.0

    def infractions_per_km_by_type(self) -> dict[str, float]:
        km = self.km_driven
        return {t.value: (n / km if km > 0 else 0.0) for t, n in self.infractions.items()}

    def to_dict(self) -> dict[str, Any]:
        return {
            "route_completion": self.route_completion,
            "infraction_penalty": self.infraction_penalty,
            "driving_score": self.driving_score,
            "infractions": {t.value: n for t, n in self.infractions.items()},
            "route_length_m": self.route_length_m,
            "duration_s": self.duration_s,
            "extended_penalty": self.extended_penalty,
            "extended_driving_score": self.extended_driving_score,
            "status": self.status.value,
            "off_route_fraction": self.off_route_fraction,
            "distance_driven_m": self.distance_driven_m,
            "infractions_per_km": self.infractions_per_km,
            "infractions_per_km_by_type": self.infractions_per_km_by_type(),
            "name": self.name,
            "extras": dict(self.extras),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> RouteResult:
        return cls(
            route_completion=d["route_completion"],
            infraction_penalty=d["infraction_penalty"],
            driving_score=d["driving_score"],
            extended_penalty=d["extended_penalty"],
            extended_driving_score=d["extended_driving_score"],
            infractions=d["infractions"],
            route_length_m=d["route_length_m"],
            duration_s=d["duration_s"],
            status=d["status"],
            off_route_fraction=d.get("off_route_fraction", 0.0),
            distance_driven_m=d.get("distance_driven_m", 0.0),
            name=d.get("name", ""),
            extras=d.get("extras", {}),
        )


def _lb1_count(r: RouteResult, t: InfractionType) -> int:
    """The count the leaderboard files: one outside-route-lanes event per route (it sums the distance)."""
    if t is InfractionType.OFF_ROUTE:
        return int(r.off_route_fraction > 0.0)
    return r.infractions[t]


def _sample_std(x: np.ndarray) -> float:
    """compute_global_statistics' spread: sqrt(sum (x - mean)^2 / (N - 1)), NaN for one route."""
    return float(x.std(ddof=1)) if len(x) > 1 else math.nan


def summarize(results: Sequence[RouteResult]) -> dict[str, Any]:
    """Scores of a set of routes, as ``compute_global_statistics`` of the leaderboard 1.0.

    ``driving_score`` is the mean of per-route DS; ``*_std`` are sample standard deviations (NaN for
    one route). ``infractions_per_km_by_type[t]`` is the sum over routes of count_t / km of that route
    (routes at RC 0 left out); ``infractions_per_km`` is the same sum over the penalised types.
    ``km_driven`` is the total of RC/100 x route length, for reference.
    """
    if len(results) == 0:
        raise ValueError("summarize needs at least one RouteResult, got an empty sequence")
    for i, r in enumerate(results):
        if not isinstance(r, RouteResult):
            raise ValueError(f"results[{i}] is {type(r).__name__}, not a RouteResult")  # noqa: TRY004 (house rule: ValueError)
    ds = np.array([r.driving_score for r in results])
    eds = np.array([r.extended_driving_score for r in results])
    rc = np.array([r.route_completion for r in results])
    pen = np.array([r.infraction_penalty for r in results])
    km = float(sum(r.km_driven for r in results))
    totals = {t.value: int(sum(r.infractions[t] for r in results)) for t in InfractionType}
    per_km = {t.value: float(sum(_lb1_count(r, t) / r.km_driven for r in results if r.route_completion > 0))
              for t in InfractionType}
    statuses: dict[str, int] = {}
    for r in results:
        statuses[r.status.value] = statuses.get(r.status.value, 0) + 1
    return {
        "n_routes": len(results),
        "driving_score": float(ds.mean()),
        "driving_score_std": _sample_std(ds),
        "extended_driving_score": float(eds.mean()),
        "extended_driving_score_std": _sample_std(eds),
        "route_completion": float(rc.mean()),
        "route_completion_std": _sample_std(rc),
        "infraction_penalty": float(pen.mean()),
        "infraction_penalty_std": _sample_std(pen),
        "km_driven": km,
        "infractions": totals,
        "infractions_per_km": float(sum(v for t, v in per_km.items() if not InfractionType(t).is_event)),
        "infractions_per_km_by_type": per_km,
        "statuses": statuses,
    }
