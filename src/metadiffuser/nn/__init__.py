"""Plain nn.Modules: MLPs, embeddings and the temporal U-Net noise model."""

from metadiffuser.nn.mlp import MLP
from metadiffuser.nn.noise_model import NoiseModel
from metadiffuser.nn.temporal_unet import TemporalUnet

__all__ = ["MLP", "NoiseModel", "TemporalUnet"]
