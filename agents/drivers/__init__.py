"""Drivers: map an environment's timestep to an action ``[throttle, brake, steer]``."""

from agents.drivers.base import Driver, make_driver, driver_names
from agents.drivers.pure_pursuit import PurePursuitDriver

__all__ = ["Driver", "PurePursuitDriver", "driver_names", "make_driver"]
