"""Building blocks: Fourier positional encoding, attention blocks, normal attention."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


class FourierEncoding(nn.Module):
    """(..., D) -> (..., D * (1 + 2F)): raw values plus sin/cos at ``2^k * pi * scale``."""

    def __init__(self, num_freqs: int = 8, scale: float = 0.5) -> None:
        super().__init__()
        self.register_buffer("freqs", (2.0 ** torch.arange(num_freqs)) * math.pi * scale, persistent=False)
        self.num_freqs = num_freqs

    def out_dim(self, d: int) -> int:
        return d * (1 + 2 * self.num_freqs)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        ang = (x[..., None] * self.freqs).flatten(-2)
        return torch.cat([x, ang.sin(), ang.cos()], dim=-1)


class Attention(nn.Module):
    """Multi-head attention of ``x`` (B, Q, C) over ``ctx`` (B, K, C) (``x`` itself if None).

    ``mask`` (Q, K) bool, True where attention is allowed; ``ctx_dim`` the context's
    width when it differs from ``dim``.
    """

    def __init__(self, dim: int, heads: int, ctx_dim: int | None = None) -> None:
        super().__init__()
        self.heads = heads
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(ctx_dim or dim, 2 * dim)
        self.out = nn.Linear(dim, dim)

    def split(self, t: torch.Tensor) -> torch.Tensor:
        b, n, c = t.shape
        return t.view(b, n, self.heads, c // self.heads).transpose(1, 2)

    def keys_values(self, ctx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-head keys and values of a context, to reuse over many query chunks."""
        k, v = self.kv(ctx).chunk(2, dim=-1)
        return self.split(k), self.split(v)

    def forward(
        self,
        x: torch.Tensor,
        ctx: torch.Tensor | None = None,
        mask: torch.Tensor | None = None,
        kv: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> torch.Tensor:
        k, v = kv if kv is not None else self.keys_values(x if ctx is None else ctx)
        o = F.scaled_dot_product_attention(self.split(self.q(x)), k, v, attn_mask=mask)
        return self.out(o.transpose(1, 2).flatten(2))


class MLP(nn.Sequential):
    def __init__(self, dim: int, hidden: int, out: int | None = None) -> None:
        super().__init__(nn.Linear(dim, hidden), nn.GELU(), nn.Linear(hidden, out or dim))


class Block(nn.Module):
    """Pre-norm transformer block: (masked) self-attention, optional cross-attention, MLP."""

    def __init__(
        self,
        dim: int,
        heads: int,
        cross: bool = False,
        self_attn: bool = True,
        mlp_ratio: int = 4,
        ctx_dim: int | None = None,
    ) -> None:
        super().__init__()
        self.self_attn = Attention(dim, heads) if self_attn else None
        self.n1 = nn.LayerNorm(dim) if self_attn else None
        self.cross = Attention(dim, heads, ctx_dim) if cross else None
        self.n2 = nn.LayerNorm(dim) if cross else None
        self.nc = nn.LayerNorm(ctx_dim or dim) if cross else None
        self.n3 = nn.LayerNorm(dim)
        self.mlp = MLP(dim, mlp_ratio * dim)

    def context(self, ctx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Keys/values of the cross-attention context (compute once, reuse per chunk)."""
        return self.cross.keys_values(self.nc(ctx))

    def self_keys_values(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Keys/values that the rows ``x`` (B, Q, C) give the self-attention, to cache."""
        return self.self_attn.keys_values(self.n1(x))

    def forward(
        self,
        x: torch.Tensor,
        ctx: torch.Tensor | None = None,
        mask: torch.Tensor | None = None,
        kv: tuple[torch.Tensor, torch.Tensor] | None = None,
        self_kv: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> torch.Tensor:
        """``self_kv``: the self-attention's keys/values (B, H, K, C / H) when ``x`` holds
        only some of the rows they come from (incremental decoding; ``mask`` (Q, K))."""
        if self.self_attn is not None:
            x = x + self.self_attn(self.n1(x), mask=mask, kv=self_kv)
        if self.cross is not None:
            x = x + self.cross(self.n2(x), kv=kv if kv is not None else self.context(ctx))
        return x + self.mlp(self.n3(x))


class NormalAttention(nn.Module):
    """Geometry-aware point embedding: each point attends over itself and its normal.

    The output projection starts at zero, so an untrained layer returns the position
    embedding unchanged and a missing normal (zero vector) can only add what it learns.
    """

    def __init__(self, dim: int, heads: int, encoding: FourierEncoding) -> None:
        super().__init__()
        self.heads = heads
        self.encoding = encoding
        self.pos = nn.Linear(encoding.out_dim(3), dim)
        self.nrm = nn.Linear(encoding.out_dim(3), dim)
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(dim, 2 * dim)
        self.out = nn.Linear(dim, dim)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, points: torch.Tensor, normals: torch.Tensor | None) -> torch.Tensor:
        """(B, N, 3), normals (B, N, 3) or None (no normals: the zero vector) -> (B, N, C)."""
        f_p = self.encoding(points)
        # Without normals every point's normal token is the same one, embedded once.
        f_n = self.encoding(points.new_zeros(1, 1, 3) if normals is None else normals)
        e_p = self.pos(f_p)
        b, n, c = e_p.shape
        h, d = self.heads, c // self.heads
        # Queries, keys and values read the embeddings only through linear maps, so they are
        # taken straight from the 51 Fourier features by the composed maps (the same values,
        # a fraction of the multiply-adds of going through the C-wide embeddings).
        k_p, v_p = F.linear(f_p, *_composed(self.kv, self.pos)).view(b, n, 2, h, d).unbind(2)
        k_n, v_n = F.linear(f_n, *_composed(self.kv, self.nrm)).view(*f_n.shape[:2], 2, h, d).unbind(2)
        q = F.linear(f_p, *_composed(self.q, self.pos)).view(b, n, h, d)
        logits = torch.stack([(q * k_p).sum(-1), (q * k_n).sum(-1)], dim=-1) / math.sqrt(d)
        att = logits.softmax(dim=-1)[..., None]  # (B, N, H, 2, 1): the point against its normal
        o = att[..., 0, :] * v_p + att[..., 1, :] * v_n
        return e_p + self.out(o.reshape(b, n, c))


def _composed(outer: nn.Linear, inner: nn.Linear) -> tuple[torch.Tensor, torch.Tensor]:
    """Weight and bias of ``outer(inner(x))`` as one linear map."""
    return outer.weight @ inner.weight, outer.weight @ inner.bias + outer.bias
