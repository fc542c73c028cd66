"""Simulated lift trials in MuJoCo MJX (checked against MuJoCo C), the inputs
planned for them, and the check of ranked or searched survivors."""
