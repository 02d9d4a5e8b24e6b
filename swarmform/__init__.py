"""swarmform: a policy compiler and robot runtime for swarms of small boards."""

__version__ = "0.1.0"
