"""Bringup, the sea command line, offline simulation, recording, replay and analysis."""
