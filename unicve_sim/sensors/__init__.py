"""Sensors: what the bus perceives, read from MuJoCo after kinematics."""
