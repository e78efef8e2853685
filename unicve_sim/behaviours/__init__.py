"""Behaviours: controls of everything that moves besides the ego bus, computed from one world snapshot."""
