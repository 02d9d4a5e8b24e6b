"""swarmform runtime: boards in the shared world. Never imports trainer/."""
