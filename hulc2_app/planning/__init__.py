"""Planning: abstract instructions into catalog subtasks (the HULC++ paper's LLM step), and a plan carried out
in closed loop by any agent."""
