"""The learned agents, built by kind (agent/kinds.py AGENT_KINDS): HULC++, the policy alone, the model-based approach
alone, and the scripted expert beside them; what an agent is and how an episode runs are tasks/episode.py's."""
