"""The bus's sensor suite inside a task: mounts in the MJCF, observables on request.

Cameras and radar sites are always mounted (they cost nothing until rendered); a task turns families on
with ``sensors=("lidar", "cameras", "radar", "bev")``. Every family reads the world once per control
step, after physics, so rays and images see the current state. Sensor noise comes from one Generator
reseeded from the environment's random state at every reset (same seed, same noise).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from unicve_sim.validation import check_fields

SENSOR_FAMILIES = ("lidar", "cameras", "radar", "bev")
EGO_BODY = "minibus/chassis"


@dataclass(frozen=True)
class SensorConfig:
    families: tuple[str, ...] = ()
    camera_modes: tuple[str, ...] = ("rgb",)
    camera_width: int = 320
    camera_height: int = 240
    lidar_backend: str = "embree"
    lidar_point_units: tuple[str, ...] = ("roof",)

    def __post_init__(self) -> None:
        check_fields(self)
        for f in self.families:
            if f not in SENSOR_FAMILIES:
                raise ValueError(f"unknown sensor family {f!r}; valid: {', '.join(SENSOR_FAMILIES)}")

    @classmethod
    def coerce(cls, value: Any) -> "SensorConfig":
        if value is None:
            return cls()
        if isinstance(value, SensorConfig):
            return value
        if isinstance(value, str):
            value = (value,) if value != "all" else SENSOR_FAMILIES
        return cls(families=tuple(value))


def mount_sensors(bus, cfg: SensorConfig):
    """Add the seven cameras and the two radar sites to the bus MJCF; returns the camera rig."""
    from unicve_sim.sensors.cameras import attach_cameras, default_camera_rig
    from unicve_sim.sensors.radar import attach_radars, default_radar_rig

    rig = default_camera_rig(cfg.camera_width, cfg.camera_height)
    attach_cameras(bus.chassis_body, rig)
    attach_radars(bus.chassis_body, default_radar_rig())
    return rig


class SensorSet:
    """Owns the per-family state (LiDAR suite, camera cache, noise generator) of one task."""

    def __init__(self, task, cfg: SensorConfig, rig):
        self.cfg = cfg
        self.rng = np.random.default_rng(0)
        self.rig = rig
        self.lidar = None
        self.cameras = None
        self.observables: dict[str, Any] = {}
        fam = set(cfg.families)
        if "lidar" in fam:
            from unicve_sim.sensors.lidar import LidarSuite, lidar_observables

            self.lidar = LidarSuite(EGO_BODY, self.rng, backend=cfg.lidar_backend)
            self.observables.update(lidar_observables(self.lidar, cfg.lidar_point_units))
        if "cameras" in fam:
            from unicve_sim.sensors.camera_renderer import CameraFrameCache, camera_observables

            self.cameras = CameraFrameCache(rig, cfg.camera_modes)
            self.observables.update(camera_observables(self.cameras))
        if "radar" in fam:
            from unicve_sim.sensors.radar import default_radar_rig, radar_observables

            self.observables.update(radar_observables(default_radar_rig(), EGO_BODY, self.rng))
        if "bev" in fam:
            from unicve_sim.sensors.bev import bev_observable, lidar_points_fn

            points = lidar_points_fn(self.lidar) if self.lidar is not None else None
            self.observables["bev"] = bev_observable(task, points_fn=points)
        for o in self.observables.values():
            o.enabled = True

    def reseed(self, random_state) -> None:
        """Draw this episode's sensor-noise seed from the environment's random state."""
        seed = int(random_state.randint(0, 2**31 - 1))
        self.rng.bit_generator.state = np.random.PCG64(seed).state

    def close(self) -> None:
        if self.cameras is not None:
            self.cameras.close()


__all__ = ["EGO_BODY", "SENSOR_FAMILIES", "SensorConfig", "SensorSet", "mount_sensors"]
