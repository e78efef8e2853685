"""Run a driver on a task for one or more episodes and collect their metrics."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from unicve_sim.actions import InvalidActionError, validate_action
from unicve_sim.metrics import EpisodeRecord


class DriverError(ValueError):
    """A driver returned something that is not a valid action."""


@dataclass
class EpisodeRun:
    record: EpisodeRecord
    steps: int
    wall_s: float
    video: Path | None = None


def run_episode(env, driver, *, max_steps: int | None = None, video: str | Path | None = None,
                video_config=None, on_step: Callable[[Any, np.ndarray], None] | None = None,
                meta: dict | None = None, hud: bool = True) -> EpisodeRun:
    """Reset ``env``, drive until the route ends (or ``max_steps``), return the episode record."""
    from unicve_sim.render.hud import draw_lines
    from unicve_sim.render.mosaic import MosaicRecorder, is_mosaic
    from unicve_sim.render.video import VideoRecorder

    task = env.task
    recorder = None
    mosaic = None  # the mosaic layout takes one frame per control step, after the step's snapshot
    t0 = time.perf_counter()
    ts = env.reset()
    driver.reset(env)
    if video is not None and is_mosaic(video_config):
        mosaic = MosaicRecorder(video, video_config, env, driver)
        try:
            mosaic.capture()
        except BaseException:
            mosaic.abort()
            raise
    elif video is not None:
        def overlay(frame):
            w = task.world
            d, state = task.next_stop_line(w)
            sig = "-" if state is None else ("red", "amber", "green")[state]
            thr, brk, st = task._last_action
            lines = [f"{task.name}  t={w.time:6.1f}s  v={w.ego_speed * 3.6:5.1f} km/h",
                     f"thr {thr:.2f} brk {brk:.2f} steer {st:+.2f}  signal {sig}",
                     f"RC {task.monitor.route_completion:5.1f}%  infractions {len(task.all_infractions())}"]
            return draw_lines(frame, lines) if hud else frame
        recorder = VideoRecorder(video, video_config, overlay=overlay)
        task.substep_callbacks.append(recorder.on_substep)
    steps = 0
    try:
        while not ts.last():
            action = driver.act(ts)
            try:
                action = validate_action(action)
            except InvalidActionError as e:
                raise DriverError(f"driver {type(driver).__name__} returned a bad action: {e}") from None
            ts = env.step(action)
            steps += 1
            if mosaic is not None:
                mosaic.capture()
            if on_step is not None:
                on_step(ts, action)
            if max_steps is not None and steps >= max_steps:
                break
    except BaseException:
        if recorder is not None:
            task.substep_callbacks.remove(recorder.on_substep)
            recorder.abort()
        if mosaic is not None:
            mosaic.abort()
        raise
    path = None
    if recorder is not None:
        task.substep_callbacks.remove(recorder.on_substep)
        path = recorder.close()
    if mosaic is not None:
        path = mosaic.close()
    if not task.monitor.done:
        task.monitor.stop()
    record = task.episode_record({"task": task.name, "steps": steps, **(meta or {})})
    return EpisodeRun(record, steps, time.perf_counter() - t0, path)
