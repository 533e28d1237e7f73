"""Annotation: language windows over recordings (SQLite), auto-annotation by the oracle."""
