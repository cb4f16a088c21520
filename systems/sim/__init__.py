"""Simulation only: ground-truth monitors, fault injection and the scripted (ground-truth) demo policy."""
