"""Off-screen mp4 recording at a fixed frame rate, driven by physics substeps.

The control step is 0.1 s; a 20 fps video needs a frame every 10 substeps, so the recorder hooks the
task's substep callback instead of the environment step.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from unicve_sim.constants import PHYSICS_TIMESTEP
from unicve_sim.validation import check_fields

X264_PRESETS = ("ultrafast", "superfast", "veryfast", "faster", "fast", "medium", "slow", "slower", "veryslow")


@dataclass(frozen=True)
class VideoConfig:
    width: int = 640
    height: int = 360
    fps: int = 20
    camera: str = "minibus/chase"
    quality: int = 7  # imageio-ffmpeg scale 0-10
    #: x264 speed preset: 'veryfast' takes about half the CPU of x264's default 'medium' for a file
    #: about 15 % larger at the same quality (measured on the mosaic: 16 vs 31 ms a 1280 x 720 frame)
    preset: str = "veryfast"

    def __post_init__(self) -> None:
        check_fields(self)
        for name in ("width", "height", "fps"):
            v = getattr(self, name)
            if not isinstance(v, int) or v <= 0:
                raise ValueError(f"video {name} must be a positive int, got {v!r}")
        if self.preset not in X264_PRESETS:
            raise ValueError(f"unknown x264 preset {self.preset!r}; valid: {', '.join(X264_PRESETS)}")
        if self.width % 16 or self.height % 8:
            raise ValueError(f"video size (width x height) {self.width}x{self.height} must be a multiple of 16x8 "
                             f"for h264")


def scene_option():
    """MuJoCo hides geom groups 3-5 by default; pedestrians (group 3) must show, proxies and debug not."""
    from dm_control.mujoco import wrapper

    from unicve_sim.constants import GROUP_PEDESTRIAN

    opt = wrapper.core.MjvOption()
    opt.geomgroup[GROUP_PEDESTRIAN] = 1
    return opt


class VideoRecorder:
    """Renders the chase camera (or any frame function) every ``1/fps`` s of simulated time.

    The environment calls ``on_substep`` after each physics chunk (25 ms by default), so 20 fps
    frames land exactly on chunk boundaries.
    """

    def __init__(self, path: str | Path, config: VideoConfig | None = None,
                 frame_fn: Callable[[object], np.ndarray] | None = None,
                 overlay: Callable[[np.ndarray], np.ndarray] | None = None):
        import imageio.v2 as imageio

        self.config = config or VideoConfig()
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = self.path.with_name(f".{self.path.stem}.tmp{self.path.suffix}")
        self._children_cpu0 = _children_cpu_s()
        self._writer = imageio.get_writer(self._tmp, fps=self.config.fps, codec="libx264",
                                          quality=self.config.quality, macro_block_size=8,
                                          ffmpeg_log_level="error",
                                          output_params=["-preset", self.config.preset])
        self._period = 1.0 / self.config.fps
        self._next_t: float | None = None
        self._frame_fn = frame_fn
        self._overlay = overlay
        self.frames = 0
        self.last_frame: np.ndarray | None = None
        self.render_s = 0.0  # drawing the frames: render() (a frame function included) and the overlay
        self.encode_s = 0.0  # writing frames into ffmpeg's pipe
        self.encoder_cpu_s: float | None = None  # ffmpeg's own CPU seconds, known after close()

    def render(self, physics) -> np.ndarray:
        c = self.config
        t0 = time.perf_counter()
        try:
            if self._frame_fn is not None:
                return self._frame_fn(physics)
            return physics.render(height=c.height, width=c.width, camera_id=c.camera,
                                  scene_option=scene_option())
        finally:
            self.render_s += time.perf_counter() - t0

    def on_substep(self, physics) -> None:
        """Called after every physics chunk; renders when a frame is due in simulated time."""
        t = float(physics.data.time)
        if self._next_t is None:
            self._next_t = t
        if t + 0.5 * PHYSICS_TIMESTEP >= self._next_t:
            self.add(self.render(physics))
            self._next_t += self._period

    def add(self, frame: np.ndarray) -> None:
        t0 = time.perf_counter()
        if self._overlay is not None:
            frame = self._overlay(frame)
            t1 = time.perf_counter()
            self.render_s += t1 - t0
            t0 = t1
        self._writer.append_data(frame)
        self.last_frame = frame
        self.frames += 1
        self.encode_s += time.perf_counter() - t0

    def close(self) -> Path:
        """Finish the file and move it into place (a crash never leaves a half-written mp4)."""
        self._writer.close()
        self.encoder_cpu_s = _children_cpu_s() - self._children_cpu0
        if self.frames == 0:
            self._tmp.unlink(missing_ok=True)
            raise RuntimeError(f"no frames recorded for {self.path}")
        self._tmp.replace(self.path)
        return self.path

    def abort(self) -> None:
        try:
            self._writer.close()
        finally:
            self._tmp.unlink(missing_ok=True)


def _children_cpu_s() -> float:
    """CPU seconds of this process's finished children (ffmpeg counts once the writer has closed)."""
    t = os.times()
    return t.children_user + t.children_system
