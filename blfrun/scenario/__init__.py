"""The scenario format: the TOML schema, its sections, overrides, and the shipped scenarios."""
