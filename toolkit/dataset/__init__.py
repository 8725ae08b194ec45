"""Simulation-to-language datasets: build from a spec, re-label without re-simulating."""
