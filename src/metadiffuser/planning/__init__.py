"""Receding-horizon control with the diffusion planner."""

from metadiffuser.planning.planner import Planner

__all__ = ["Planner"]
