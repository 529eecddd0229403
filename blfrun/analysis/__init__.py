"""Judgement of a run: Theorem 1's constants (theory) and the checks."""
