"""Run a driver on a task for one episode and collect its metrics (and, on request, a video).

``run_episode(env, driver, seed=s)`` starts the episode a fresh ``tasks.load(name, seed=s)`` starts,
on the environment it is given (the model is not recompiled), so a batch of episodes can reuse one
environment and any of them is reproduced alone from its own seed.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from unicve_sim.actions import InvalidActionError, validate_action
from unicve_sim.metrics import EpisodeRecord
from unicve_sim.progress import EpisodeProgress, as_progress


class DriverError(ValueError):
    """A driver returned something that is not a valid action."""


@dataclass
class EpisodeRun:
    """An episode's record, its length and wall time, and where that wall time went.

    ``timings`` (seconds). Wall time on the caller's thread: ``simulate`` (the driver and the
    environment's steps); with the chase video, ``render`` and ``encode`` (its frames are drawn and
    piped inside the steps, and not counted in ``simulate``); with the mosaic, ``capture`` (handing
    frames to its render threads, waiting for them included). CPU time: with the mosaic,
    ``render_cpu`` (``inputs_cpu`` + ``cameras_cpu`` + ``lidar_cpu`` + ``compose_cpu``) and
    ``encode_cpu`` on its threads, overlapping the simulation; ``encoder_cpu``, ffmpeg's own process.
    """

    record: EpisodeRecord
    steps: int
    wall_s: float
    video: Path | None = None
    timings: dict[str, float] = field(default_factory=dict)
    video_frames: int = 0


def run_episode(env, driver, *, max_steps: int | None = None, video: str | Path | None = None,
                video_config=None, on_step: Callable[[Any, np.ndarray], None] | None = None,
                meta: dict | None = None, hud: bool = True, seed: int | None = None,
                progress: bool | EpisodeProgress | None = None) -> EpisodeRun:
    """Reset ``env``, drive until the route ends (or ``max_steps``), return the episode record.

    ``seed``: the episode ``tasks.load(name, seed=seed)`` would start (``env.reset(seed=seed)``);
    ``None`` continues the environment's random state. ``progress``: ``True`` for a bar of the
    episode's route completion (:class:`unicve_sim.progress.EpisodeProgress`), or a bar to feed; a bar
    given is fed but not closed (the caller may add to it, e.g. the score), one made here is closed.
    """
    from unicve_sim.render.hud import draw_lines
    from unicve_sim.render.mosaic import MosaicRecorder, is_mosaic
    from unicve_sim.render.video import VideoRecorder

    task = env.task
    if not (progress is None or isinstance(progress, (bool, EpisodeProgress))):
        raise ValueError(f"progress must be a bool, None or an EpisodeProgress, got {progress!r}")
    recorder = None
    mosaic = None  # the mosaic layout takes one frame per control step, after the step's snapshot
    t0 = time.perf_counter()
    ts = env.reset(seed=seed) if seed is not None else env.reset()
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
    bar = own_bar = None
    sim_s = 0.0
    steps = 0
    try:
        bar = as_progress(progress, task.name if seed is None else f"{task.name} seed {seed}")
        own_bar = bar is not None and bar is not progress
        if bar is not None:
            bar.update_from(env, force=True)
        while not ts.last():
            t_step = time.perf_counter()
            action = driver.act(ts)
            try:
                action = validate_action(action)
            except InvalidActionError as e:
                raise DriverError(f"driver {type(driver).__name__} returned a bad action: {e}") from None
            ts = env.step(action)
            sim_s += time.perf_counter() - t_step
            steps += 1
            if bar is not None:
                bar.update_from(env)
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
        if own_bar:
            bar.close()
        raise
    path = None
    frames = 0
    timings = {"simulate": sim_s}
    if recorder is not None:
        task.substep_callbacks.remove(recorder.on_substep)
        path = recorder.close()
        frames = recorder.frames
        # the chase camera renders inside the environment's steps: that time is not simulation
        timings.update(simulate=sim_s - recorder.render_s - recorder.encode_s, render=recorder.render_s,
                       encode=recorder.encode_s, encoder_cpu=recorder.encoder_cpu_s or 0.0)
    if mosaic is not None:
        path = mosaic.close()
        frames = mosaic.frames
        timings.update(capture=mosaic.capture_s, render_cpu=mosaic.render_cpu_s, encode_cpu=mosaic.cpu_s["encode"],
                       encoder_cpu=mosaic.ffmpeg_cpu_s or 0.0,
                       **{f"{k}_cpu": v for k, v in mosaic.cpu_s.items() if k != "encode"})
    if not task.monitor.done:
        task.monitor.stop()
    if bar is not None:
        bar.update_from(env, force=True)
    meta = {"task": task.name, "steps": steps, **({} if seed is None else {"seed": int(seed)}), **(meta or {})}
    record = task.episode_record(meta)
    if own_bar:
        r = record.result
        bar.close(RC=f"{r.route_completion:.1f}", DS=f"{r.driving_score:.1f}")
    return EpisodeRun(record, steps, time.perf_counter() - t0, path, timings, frames)
