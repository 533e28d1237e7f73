"""Agents: anything that acts on the play table (the scripted expert, later learned policies) and their rollouts."""
