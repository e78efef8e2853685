"""Progress within one episode, as a tqdm bar: route completion, simulated time, its speed and an ETA.

A bar that counts episodes stands still through a single long one (the passenger route is minutes
of wall time), so the bar here moves with the route: its fill is the route completion in percent,
its ETA is tqdm's estimate from the rate of route progress, and its postfix gives the simulated time,
the episode's time limit and the simulated seconds per wall second. ``run``, ``demo``, ``view`` and
any data-collection loop use the same helper::

    with EpisodeProgress("bus_route/expert seed 0") as bar:
        while not ts.last():
            ts = env.step(driver.act(ts))
            bar.update_from(env)          # or bar.update(route_completion_pct, sim_time_s)

The bar redraws at most every ``mininterval`` seconds, so calling it every step costs microseconds.
"""

from __future__ import annotations

import math
import sys
import time
from typing import IO, Any, Self

BAR_FORMAT = "{desc}: {percentage:5.1f}% route|{bar}| {elapsed}<{remaining}{postfix}"


class EpisodeProgress:
    """A tqdm bar over one episode's route completion (0-100 %), with simulated time and speed.

    ``disable=True`` makes every call a no-op (the same code path with the display off). Extra
    keyword arguments of :meth:`update` / :meth:`close` (``DS=...``) are shown after the speed.
    """

    def __init__(self, desc: str = "", *, disable: bool = False, leave: bool = True, file: IO[str] | None = None,
                 mininterval: float = 0.5, position: int | None = None):
        from tqdm import tqdm

        if not math.isfinite(mininterval) or mininterval < 0:
            raise ValueError(f"mininterval must be >= 0 seconds, got {mininterval!r}")
        self.disable = bool(disable)
        self.mininterval = float(mininterval)
        # miniters=0 turns off tqdm's dynamic miniters: a bus waiting at a red light makes no route
        # progress, and the bar must still redraw its time and speed meanwhile. Route progress comes in
        # bursts (stops at lights and stops), so the ETA leans on the long-run rate (smoothing 0.05).
        self._bar = tqdm(total=100.0, desc=desc, disable=self.disable, leave=leave, file=file or sys.stderr,
                         bar_format=BAR_FORMAT, miniters=0, mininterval=0.0, position=position,
                         dynamic_ncols=True, smoothing=0.05)
        self._t0 = time.perf_counter()
        self._sim0: float | None = None
        self._last_draw = -math.inf
        self.route_completion = 0.0
        self.sim_time_s = 0.0
        self.limit_s: float | None = None

    # -- feeding it -------------------------------------------------------------------------------------------
    def update(self, route_completion: float, sim_time_s: float, *, limit_s: float | None = None,
               force: bool = False, **extra: Any) -> None:
        """Record the episode's state: route completion in percent and simulated seconds so far."""
        if self.disable:
            return
        rc = float(route_completion)
        t = float(sim_time_s)
        if not (math.isfinite(rc) and math.isfinite(t)):
            raise ValueError(f"progress needs finite values, got route_completion={route_completion!r}, "
                             f"sim_time_s={sim_time_s!r}")
        if self._sim0 is None:
            self._sim0 = t
        self.route_completion = min(100.0, max(self.route_completion, rc))  # the bar only moves forward
        self.sim_time_s = t
        if limit_s is not None:
            self.limit_s = float(limit_s)
        now = time.perf_counter()
        if not force and now - self._last_draw < self.mininterval:
            return
        self._last_draw = now
        self._bar.set_postfix_str(self._postfix(now, extra), refresh=False)
        self._bar.update(self.route_completion - self._bar.n)  # redraws (mininterval is ours)

    def update_from(self, env, *, force: bool = False, **extra: Any) -> None:
        """:meth:`update` from a task environment: its route monitor and its physics clock."""
        if self.disable:
            return
        task = env.task
        monitor = getattr(task, "monitor", None)
        rc = float(getattr(monitor, "route_completion", 0.0)) if monitor is not None else 0.0
        limit = getattr(monitor, "timeout_limit_s", None)
        self.update(rc, float(env.physics.data.time), limit_s=limit, force=force, **extra)

    def close(self, **extra: Any) -> None:
        """Draw the final state (with ``extra``, e.g. the driving score) and end the bar's line."""
        if not self.disable:
            self._bar.set_postfix_str(self._postfix(time.perf_counter(), extra), refresh=False)
            self._bar.update(self.route_completion - self._bar.n)
        self._bar.close()

    # -- reading it -------------------------------------------------------------------------------------------
    @property
    def wall_s(self) -> float:
        return time.perf_counter() - self._t0

    @property
    def sim_speed(self) -> float:
        """Simulated seconds per wall second since the bar started (0 before the first update)."""
        wall = self.wall_s
        if self._sim0 is None or wall <= 0:
            return 0.0
        return (self.sim_time_s - self._sim0) / wall

    def _postfix(self, now: float, extra: dict[str, Any]) -> str:
        wall = now - self._t0
        speed = (self.sim_time_s - (self._sim0 or 0.0)) / wall if wall > 0 else 0.0
        limit = f"/{self.limit_s:.0f}" if self.limit_s is not None and math.isfinite(self.limit_s) else ""
        parts = [f"t {self.sim_time_s:.1f}{limit} s sim", f"{speed:.1f} sim-s/s"]
        parts += [f"{k} {v}" for k, v in extra.items()]
        return ", ".join(parts)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def as_progress(progress: bool | EpisodeProgress | None, desc: str) -> EpisodeProgress | None:
    """``True``: a new bar named ``desc``; an :class:`EpisodeProgress`: itself; ``None``/``False``: none."""
    if progress is None or progress is False:
        return None
    if progress is True:
        return EpisodeProgress(desc)
    if isinstance(progress, EpisodeProgress):
        return progress
    raise ValueError(f"progress must be a bool, None or an EpisodeProgress, got {progress!r}")


__all__ = ["BAR_FORMAT", "EpisodeProgress", "as_progress"]
