"""The command line and everything only it uses: CLI, console entry, check targets, sweeps, docs generation."""
