"""Recording: crash-safe MCAP play logs, their reader, recovery, collection and the dataset cache."""
