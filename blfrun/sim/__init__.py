"""Integration: the Dormand–Prince integrator, the engines (numpy, sampled, compiled) and their protocol."""
