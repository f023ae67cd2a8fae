"""Plain nn.Modules: MLPs, embeddings and the noise models (temporal U-Net, plan transformer)."""

from metadiffuser.nn.mlp import MLP
from metadiffuser.nn.noise_model import NoiseModel
from metadiffuser.nn.plan_transformer import PlanTransformer
from metadiffuser.nn.temporal_unet import TemporalUnet

__all__ = ["MLP", "NoiseModel", "PlanTransformer", "TemporalUnet"]
