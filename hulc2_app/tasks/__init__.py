"""Tasks: the catalog, symbolic state, oracle, scripted skills, play and chains."""
