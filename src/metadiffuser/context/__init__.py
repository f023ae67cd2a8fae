"""Task-oriented context: the encoder E and the conditional reward and dynamics models."""

from metadiffuser.context.models import ContextEncoder, ContextModel, DynamicsModel, RewardModel

__all__ = ["ContextEncoder", "ContextModel", "DynamicsModel", "RewardModel"]
