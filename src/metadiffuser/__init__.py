"""MetaDiffuser: a context-conditioned diffusion planner for offline meta-RL (Ni et al., ICML 2023).

Pipeline, one sub-package per stage:
envs -> data -> context -> diffusion -> planning -> evaluation.
"""

__version__ = "0.1.0"
