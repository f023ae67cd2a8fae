"""Diffusion process, noise schedules, solvers and guidance (separate pieces that compose)."""

from metadiffuser.diffusion.guidance import DynamicsGuide, RewardGuide, SumGuide, cfg_combine, dual_guide
from metadiffuser.diffusion.process import GaussianDiffusion, pin
from metadiffuser.diffusion.solvers import SolverOptions, sample

__all__ = ["GaussianDiffusion", "pin", "SolverOptions", "sample", "cfg_combine", "RewardGuide", "DynamicsGuide", "SumGuide", "dual_guide"]
