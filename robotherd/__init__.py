"""robotherd: herd a robot swarm to a target distribution with a learned leader."""

__version__ = "0.1.0"
