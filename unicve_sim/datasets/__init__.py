"""Datasets generated from the simulator (no external data ships with the project)."""
