"""unicve-sim: a MuJoCo/dm_control simulator of an autonomous minibus on a passenger route."""

from __future__ import annotations

import os

# Off-screen rendering on a headless machine: EGL (Mesa) works here, osmesa does not.
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

__version__ = "0.1.0"
