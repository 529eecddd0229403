"""Process machinery beneath everything: signals that cannot be lost, the memo tables, numba's cache."""
