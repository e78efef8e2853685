"""dm_control composer entities of the simulated world."""

from unicve_sim.entities.flat_ground import FlatGround
from unicve_sim.entities.minibus import Minibus, MinibusSpec

__all__ = ["FlatGround", "Minibus", "MinibusSpec"]
