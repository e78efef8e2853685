"""JTPWM: the joint-trajectory-prediction world model (M scene-level modes, optional bus-plan input)."""

from agents.world_model.model import JTPWM, ModelConfig

__all__ = ["JTPWM", "ModelConfig"]
