"""Evaluation: single tasks (`evaluate policy`, tasks.py) and CALVIN's long-horizon chains (`eval`, benchmark.py)."""
