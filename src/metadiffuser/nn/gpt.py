"""A small GPT-style causal transformer (pre-LayerNorm blocks), the backbone of Prompt-DT."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class CausalSelfAttention(nn.Module):
    def __init__(self, dim: int, n_head: int, dropout: float = 0.0):
        super().__init__()
        if dim % n_head:
            raise ValueError(f"embedding dim {dim} is not divisible by {n_head} heads")
        self.n_head, self.dropout = n_head, dropout
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor, key_valid: torch.Tensor | None = None) -> torch.Tensor:
        """x [B, T, D]; key_valid [B, T] bool (False: a padding token no query may attend to)."""
        B, T, D = x.shape
        q, k, v = self.qkv(x).view(B, T, 3, self.n_head, D // self.n_head).permute(2, 0, 3, 1, 4)
        mask = torch.ones(T, T, dtype=torch.bool, device=x.device).tril()
        if key_valid is not None:
            # every query keeps its own position, so a padding row never sees an empty set
            mask = (mask & key_valid[:, None, None, :]) | torch.eye(T, dtype=torch.bool, device=x.device)
        y = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, dropout_p=self.dropout if self.training else 0.0)
        return self.proj(y.transpose(1, 2).reshape(B, T, D))


class Block(nn.Module):
    def __init__(self, dim: int, n_head: int, dropout: float = 0.0):
        super().__init__()
        self.ln1, self.ln2 = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.attn = CausalSelfAttention(dim, n_head, dropout)
        self.mlp = nn.Sequential(nn.Linear(dim, 4 * dim), nn.GELU(), nn.Linear(4 * dim, dim), nn.Dropout(dropout))

    def forward(self, x: torch.Tensor, key_valid: torch.Tensor | None = None) -> torch.Tensor:
        x = x + self.attn(self.ln1(x), key_valid)
        return x + self.mlp(self.ln2(x))


class CausalTransformer(nn.Module):
    """Token embeddings [B, T, D] -> contextualised tokens [B, T, D]; token t sees tokens <= t."""

    def __init__(self, dim: int, n_layer: int, n_head: int, max_tokens: int, dropout: float = 0.0):
        super().__init__()
        self.max_tokens = max_tokens
        self.pos = nn.Parameter(torch.zeros(1, max_tokens, dim))
        self.drop = nn.Dropout(dropout)
        self.blocks = nn.ModuleList(Block(dim, n_head, dropout) for _ in range(n_layer))
        self.ln_f = nn.LayerNorm(dim)

    def forward(self, x: torch.Tensor, key_valid: torch.Tensor | None = None) -> torch.Tensor:
        if x.shape[1] > self.max_tokens:
            raise ValueError(f"sequence of {x.shape[1]} tokens exceeds the transformer's {self.max_tokens}")
        x = self.drop(x + self.pos[:, : x.shape[1]])
        for block in self.blocks:
            x = block(x, key_valid)
        return self.ln_f(x)
