"""The vocabulary every stage shares: errors, statuses, modes, plugins, the scenario-section base, files."""
