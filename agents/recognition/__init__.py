"""Pedestrian behaviour recognition (HGNN-MSTF) and context-dependent intention."""
