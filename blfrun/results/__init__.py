"""A finished run: simulation to a Run, its metrics, its folder's integrity records."""
