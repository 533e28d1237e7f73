"""Simulation: the MuJoCo play table, its robot controller and cameras."""
