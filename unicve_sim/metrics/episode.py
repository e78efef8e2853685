"""One episode's record: the route score, the infractions behind it, the interaction profiles.

Saved as one JSON file per episode so evaluation sets can be summarised and plotted later without
re-running the simulator.
"""

from __future__ import annotations

import os
import types
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from unicve_sim.io import atomic_write_json, read_json
from unicve_sim.metrics.driving_score import RouteResult
from unicve_sim.metrics.infractions import Infraction, count_by_type
from unicve_sim.metrics.profiles import ProfileRecorder


@dataclass(frozen=True)
class EpisodeRecord:
    """Score, infractions and profiles of one episode; ``meta`` holds task name, seed, driver, etc.

    The infraction list must agree with the counts in ``result`` (checked), so the record is one
    consistent account of the episode.
    """

    result: RouteResult
    infractions: tuple[Infraction, ...]
    profiles: Mapping[str, Any] | None = None  # ProfileRecorder.snapshot(): columns as read-only arrays
    meta: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        infs = tuple(self.infractions)
        for i, inf in enumerate(infs):
            if not isinstance(inf, Infraction):
                raise ValueError(f"infractions[{i}] is {type(inf).__name__}, not an Infraction")  # noqa: TRY004 (house rule: ValueError)
        counts = {t: n for t, n in count_by_type(infs).items()}
        if counts != dict(self.result.infractions):
            diff = {
                t.value: (counts[t], self.result.infractions[t])
                for t in counts
                if counts[t] != self.result.infractions[t]
            }
            raise ValueError(f"infraction list disagrees with result counts (list, result): {diff}")
        object.__setattr__(self, "infractions", infs)
        prof = self.profiles
        if isinstance(prof, ProfileRecorder):
            prof = prof.snapshot()
        elif prof is not None:
            prof = ProfileRecorder.from_dict(prof).snapshot()  # validates
        object.__setattr__(self, "profiles", prof)
        object.__setattr__(self, "meta", types.MappingProxyType(dict(self.meta)))

    @classmethod
    def from_monitor(
        cls,
        monitor: Any,
        profiles: ProfileRecorder | None = None,
        meta: Mapping[str, Any] | None = None,
    ) -> EpisodeRecord:
        """Record from a :class:`RouteMonitor` (its result and infractions) and a profile recorder."""
        return cls(
            result=monitor.result(), infractions=monitor.infractions, profiles=profiles, meta=meta or {}
        )

    def profile_recorder(self) -> ProfileRecorder | None:
        return None if self.profiles is None else ProfileRecorder.from_dict(self.profiles)

    def to_dict(self) -> dict[str, Any]:
        return {
            "result": self.result.to_dict(),
            "infractions": [i.to_dict() for i in self.infractions],
            "profiles": None if self.profiles is None else ProfileRecorder.from_dict(self.profiles).to_dict(),
            "meta": dict(self.meta),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> EpisodeRecord:
        return cls(
            result=RouteResult.from_dict(d["result"]),
            infractions=tuple(Infraction.from_dict(x) for x in d["infractions"]),
            profiles=d.get("profiles"),
            meta=d.get("meta", {}),
        )

    def save_json(self, path: str | os.PathLike) -> None:
        atomic_write_json(path, self.to_dict())

    @classmethod
    def load_json(cls, path: str | os.PathLike) -> EpisodeRecord:
        return cls.from_dict(read_json(path, "episode record"))


def load_results(paths: Iterable[str | os.PathLike]) -> list[RouteResult]:
    """Route results of saved episodes, for :func:`summarize`."""
    return [EpisodeRecord.load_json(p).result for p in paths]
