"""The two rigging networks.

* :class:`CoarseNet` sees a shape in its PCA frame (any orientation) and predicts the
  rotation to the canonical working frame plus rough bone heads (for the hand cubes), and
  (``NetConfig.coarse_turns``) how likely each of the 24 axis turns of the PCA frame is
  to be the working frame's nearest, a prior for the frame search.
* :class:`FineNet` sees the shape in the canonical working frame and predicts, per bone,
  posed head/tail, rest head/tail and the pose-to-rest rotation (structure-aware bone
  decoder, next-child-bone prediction), then per-point blend weights conditioned on the
  predicted skeleton (each point's offsets to the 52 bone segments, with the shape
  latents and bone tokens as context).
* :class:`FrameCritic` (optional, ``NetConfig.critic``) reads the fine stage's latents
  and scores whether the shape really lies in the working frame (upright, facing +Z),
  so that inference can pick among candidate frames.

Frames (all in normalised units: centred on the input's centroid, divided by its RMS
radius): *PCA* frame (:func:`geometry.pca_frame`), *working* frame ``W`` (the canonical
axes, +Y up, facing +Z, left +X, of the character's posed hips), and the *rest* frame
(the T-pose, which shares ``W``'s coordinates for points bound to the hips).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, fields

import numpy as np
import torch
from torch import nn

from ..skeleton import LEVELS, MIRROR, NUM_BONES, NUM_LEVELS, PARENTS
from .geometry import (
    AXIS_TURNS,
    farthest_point_indices,
    gather_points,
    project_rotation,
    rotation_from_6d,
    segment_features,
)
from .layers import Block, FourierEncoding, NormalAttention

#: Per-bone output layout of the fine bone decoder.
POSED_HEAD, POSED_TAIL, REST_HEAD, REST_TAIL = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)
ROT6D = slice(12, 18)
BONE_OUT = 18
#: What a bone token is told about its parent: posed head/tail, rest head/tail.
PARENT_IN = 12
_IDENTITY_6D = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0)


@dataclass
class StageConfig:
    """Size of one stage."""

    width: int = 256
    heads: int = 8
    latents: int = 256
    encoder_layers: int = 4
    decoder_layers: int = 3
    num_points: int = 4096


@dataclass
class NetConfig:
    """Both stages plus the weight decoder's width."""

    coarse: StageConfig = field(
        default_factory=lambda: StageConfig(
            width=192, heads=6, latents=128, encoder_layers=3, decoder_layers=2, num_points=2048
        )
    )
    fine: StageConfig = field(default_factory=StageConfig)
    weight_width: int = 128
    weight_heads: int = 4
    weight_mlp_ratio: int = 2
    critic: bool = False
    coarse_turns: bool = False

    def to_json(self) -> str:
        return json.dumps(asdict(self))

    @classmethod
    def from_json(cls, text: str) -> NetConfig:
        d = json.loads(text)
        return cls(
            coarse=StageConfig(**d["coarse"]),
            fine=StageConfig(**d["fine"]),
            weight_width=d["weight_width"],
            weight_heads=d["weight_heads"],
            weight_mlp_ratio=d["weight_mlp_ratio"],
            critic=d.get("critic", False),  # weights from before the critic have none
            coarse_turns=d.get("coarse_turns", False),  # nor from before the turn classifier
        )


def ancestor_mask() -> torch.Tensor:
    """(52, 52) bool: bone i may attend bone j iff j is i or one of its ancestors."""
    mask = torch.eye(NUM_BONES, dtype=torch.bool)
    for i in range(NUM_BONES):
        p = int(PARENTS[i])
        if p >= 0:
            mask[i] |= mask[p]
    return mask


def parent_values(bone_out: torch.Tensor) -> torch.Tensor:
    """(B, 52, >=12) per-bone outputs -> (B, 52, 12) each bone's parent's (zero for the root)."""
    parents = torch.as_tensor(PARENTS, device=bone_out.device).clamp_min(0)
    vals = bone_out[:, parents, :PARENT_IN]
    vals[:, PARENTS < 0] = 0.0
    return vals


class ShapeEncoder(nn.Module):
    """Points -> M latent tokens: FPS latents cross-attend all point embeddings, then a trunk."""

    def __init__(self, cfg: StageConfig, use_normals: bool) -> None:
        super().__init__()
        self.cfg = cfg
        self.encoding = FourierEncoding()
        self.use_normals = use_normals
        if use_normals:
            self.embed = NormalAttention(cfg.width, cfg.heads, self.encoding)
        else:
            self.embed = nn.Linear(self.encoding.out_dim(3), cfg.width)
        self.cross = Block(cfg.width, cfg.heads, cross=True, self_attn=False)
        self.trunk = nn.ModuleList(Block(cfg.width, cfg.heads) for _ in range(cfg.encoder_layers))
        self.norm = nn.LayerNorm(cfg.width)

    def embed_points(self, points: torch.Tensor, normals: torch.Tensor | None) -> torch.Tensor:
        """(B, N, 3) [+ normals (B, N, 3)] -> (B, N, C)."""
        if self.use_normals:
            return self.embed(points, normals)
        return self.embed(self.encoding(points))

    def forward(
        self,
        points: torch.Tensor,
        normals: torch.Tensor | None = None,
        latent_index: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """(B, N, 3) -> (B, M, C) latents. ``latent_index`` (B, M): the points' farthest-point
        sample where the caller has it already (the same points moved rigidly give the same)."""
        tokens = self.embed_points(points, normals)
        if latent_index is None:
            latent_index = self.latent_index(points)
        lat = self.cross(gather_points(tokens, latent_index), ctx=tokens)
        for blk in self.trunk:
            lat = blk(lat)
        return self.norm(lat)

    @torch.no_grad()
    def latent_index(self, points: torch.Tensor, count: int | None = None) -> torch.Tensor:
        """(B, N, 3) -> (B, M) indices of the latent points: a farthest-point sample of M =
        ``count`` points (default: the configured number)."""
        return farthest_point_indices(points.float(), count or self.cfg.latents)


class CoarseNet(nn.Module):
    """PCA-frame points -> (52 bone heads (B, 52, 3) in the PCA frame, rotation PCA->W (B, 3, 3),
    turn logits (B, 24) or None).

    The turn logits (with ``turns``) classify which of :data:`~.geometry.AXIS_TURNS` lies
    nearest the rotation PCA->W. Where front and back look alike, a regressed rotation
    picks one of them or a frame between; a distribution over the turns says how sure it is.
    """

    def __init__(self, cfg: StageConfig, turns: bool = False) -> None:
        super().__init__()
        self.encoder = ShapeEncoder(cfg, use_normals=False)
        self.query = nn.Parameter(torch.randn(NUM_BONES + 1, cfg.width) * 0.02)
        self.blocks = nn.ModuleList(
            Block(cfg.width, cfg.heads, cross=True) for _ in range(cfg.decoder_layers)
        )
        self.norm = nn.LayerNorm(cfg.width)
        self.bone_head = nn.Linear(cfg.width, 3)
        self.frame_head = nn.Linear(cfg.width, 6)
        self.turn_head: nn.Linear | None = None
        if turns:
            self.add_turn_head()

    def add_turn_head(self) -> None:
        """Give the frame token the (untrained) turn classifier: 24 logits, one per axis turn."""
        self.turn_head = nn.Linear(self.frame_head.in_features, len(AXIS_TURNS)).to(self.frame_head.weight)

    def forward(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        lat = self.encoder(points)
        x = self.query.expand(points.shape[0], -1, -1)
        kvs = [blk.context(lat) for blk in self.blocks]
        for blk, kv in zip(self.blocks, kvs, strict=True):
            x = blk(x, kv=kv)
        x = self.norm(x).float()
        with torch.autocast(x.device.type, enabled=False):  # coordinates in fp32
            frame = x[:, NUM_BONES]
            turns = None if self.turn_head is None else self.turn_head(frame)
            return self.bone_head(x[:, :NUM_BONES]), rotation_from_6d(self.frame_head(frame)), turns


class BoneDecoder(nn.Module):
    """Structure-aware decoder: 52 bone tokens, each attending only to its ancestors,
    each told its parent's prediction; run level by level at inference."""

    def __init__(self, cfg: StageConfig) -> None:
        super().__init__()
        # Few, low frequencies: a parent's prediction error must not scramble its encoding.
        self.encoding = FourierEncoding(num_freqs=4)
        self.query = nn.Parameter(torch.randn(NUM_BONES, cfg.width) * 0.02)
        self.parent_embed = nn.Linear(self.encoding.out_dim(PARENT_IN), cfg.width)
        self.blocks = nn.ModuleList(
            Block(cfg.width, cfg.heads, cross=True) for _ in range(cfg.decoder_layers)
        )
        self.norm = nn.LayerNorm(cfg.width)
        self.head = nn.Linear(cfg.width, BONE_OUT)
        self.register_buffer("mask", ancestor_mask(), persistent=False)
        # The bones sorted by tree level, level i's at by_level[level_starts[i] : level_starts[i + 1]]:
        # a slice, with no device sync to find them.
        self.register_buffer("by_level", torch.as_tensor(np.argsort(LEVELS, kind="stable")), persistent=False)
        self.level_starts = [0, *np.cumsum(np.bincount(LEVELS)).tolist()]
        self.register_buffer("bias", torch.tensor((0.0,) * 12 + _IDENTITY_6D), persistent=False)

    def step(
        self, kvs: list, parents: torch.Tensor, rows: torch.Tensor | None = None, cache: list | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One pass given parent values (B, 52, 12) -> tokens (B, 52, C), outputs (B, 52, 18).

        With ``rows`` (R,) and ``cache`` (one (keys, values) pair per block, None at first),
        only those bones -> (B, R, C), (B, R, 18): they attend to the cached keys/values of
        the bones decoded before them, and their own are added to ``cache`` (in place).
        """
        query, mask = self.query, self.mask
        if rows is not None:
            query, mask, parents = query[rows], mask[rows], parents[:, rows]
        x = query + self.parent_embed(self.encoding(parents))
        for i, (blk, kv) in enumerate(zip(self.blocks, kvs, strict=True)):
            if cache is not None:  # per-head keys/values (B, H, 52, d) of the bones so far
                old = cache[i] or (None, None)
                new = blk.self_keys_values(x)
                cache[i] = tuple(_place_rows(o, n, rows, dim=2) for o, n in zip(old, new, strict=True))
            x = blk(x, mask=mask, kv=kv, self_kv=None if cache is None else cache[i])
        x = self.norm(x)
        with torch.autocast(x.device.type, enabled=False):  # coordinates in the weights' precision
            return x, self.head(x.to(self.head.weight.dtype)) + self.bias

    def forward(
        self, latents: torch.Tensor, teacher: torch.Tensor | None = None, levels: int = NUM_LEVELS
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Latents (B, M, C) -> (tokens (B, 52, C), outputs (B, 52, 18)).

        With ``teacher`` (B, 52, >=12) ground-truth bone values, one pass conditioned on
        the true parents (training). Without, next-child-bone prediction: one pass per
        tree level, each fixing that level's bones from the already predicted parents;
        ``levels`` < 11 stops early (only the first ``levels`` levels are valid).
        """
        kvs = [blk.context(latents) for blk in self.blocks]
        if teacher is not None:
            return self.step(kvs, parent_values(teacher))
        # A bone's token depends only on its own and its ancestors' parent values, which are
        # all final once its level is reached; so each level's bones are computed once, at
        # their level, attending to the cached keys/values of the bones before them (as a
        # language model caches its past). The result is the fixed point of :meth:`step`:
        # one more pass given these outputs as parents returns them (tests).
        b = latents.shape[0]
        out = torch.zeros(b, NUM_BONES, BONE_OUT, device=latents.device, dtype=self.head.weight.dtype)
        tokens, cache = None, [None] * len(self.blocks)
        for level in range(levels):
            rows = self.by_level[self.level_starts[level] : self.level_starts[level + 1]]
            x, step_out = self.step(kvs, parent_values(out).to(latents.dtype), rows, cache)
            out = out.index_copy(1, rows, step_out)
            tokens = _place_rows(tokens, x, rows)
        return tokens, out


def _place_rows(
    full: torch.Tensor | None, part: torch.Tensor, rows: torch.Tensor, dim: int = 1
) -> torch.Tensor:
    """``full`` (zeros if None; 52 bones along ``dim``) with the bones ``rows`` set to ``part``;
    out of place, so that autograd can run through decoding."""
    if full is None:
        full = part.new_zeros(part.shape[:dim] + (NUM_BONES,) + part.shape[dim + 1 :])
    return full.index_copy(dim, rows, part)


class WeightDecoder(nn.Module):
    """Per-point blend-weight logits from the point, its offsets to the predicted bone
    segments, the shape latents and the bone tokens."""

    def __init__(self, width: int, heads: int, ctx_width: int, mlp_ratio: int) -> None:
        super().__init__()
        self.encoding = FourierEncoding()
        self.embed = NormalAttention(width, heads, self.encoding)
        self.skeleton = nn.Linear(NUM_BONES * 5, width)
        blocks = {"cross": True, "self_attn": False, "ctx_dim": ctx_width, "mlp_ratio": mlp_ratio}
        self.latent_block = Block(width, heads, **blocks)
        self.bone_block = Block(width, heads, **blocks)
        self.norm = nn.LayerNorm(width)
        self.head = nn.Linear(width, NUM_BONES)
        self.distance_gain = nn.Parameter(torch.tensor(10.0))

    def context(self, latents: torch.Tensor, bone_tokens: torch.Tensor) -> tuple:
        """Keys/values of both contexts, computed once per shape."""
        return self.latent_block.context(latents), self.bone_block.context(bone_tokens)

    def forward(
        self,
        points: torch.Tensor,
        normals: torch.Tensor | None,
        heads: torch.Tensor,
        tails: torch.Tensor,
        context: tuple,
    ) -> torch.Tensor:
        """(B, Q, 3) query points (+ normals) and posed segments (B, 52, 3) -> logits (B, Q, 52)."""
        seg = segment_features(points.float(), heads.float(), tails.float())
        h = self.embed(points, normals)
        h = h + self.skeleton(seg.flatten(-2).to(h.dtype))
        h = self.latent_block(h, kv=context[0])
        h = self.bone_block(h, kv=context[1])
        h = self.norm(h).float()
        with torch.autocast(h.device.type, enabled=False):
            return self.head(h) - self.distance_gain * seg[..., 3]


class FineNet(nn.Module):
    """Working-frame points (+ normals) -> bones, pose-to-rest rotations, blend weights."""

    def __init__(self, cfg: StageConfig, weight_width: int, weight_heads: int, weight_mlp_ratio: int) -> None:
        super().__init__()
        self.encoder = ShapeEncoder(cfg, use_normals=True)
        self.bones = BoneDecoder(cfg)
        self.weights = WeightDecoder(weight_width, weight_heads, cfg.width, weight_mlp_ratio)

    def forward(
        self,
        points: torch.Tensor,
        normals: torch.Tensor | None,
        teacher: torch.Tensor | None = None,
        levels: int = NUM_LEVELS,
        latent_index: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """-> (latents (B, M, C), bone tokens (B, 52, C), bone outputs (B, 52, 18));
        ``latent_index``: see :meth:`ShapeEncoder.forward`."""
        lat = self.encoder(points, normals, latent_index)
        tokens, out = self.bones(lat, teacher, levels)
        return lat, tokens, out


class FrameCritic(nn.Module):
    """Fine-stage latents (B, M, C) of a shape without normals -> (B,) logit that the shape
    lies in its working frame (within about 30°) rather than turned away from it.

    The fine stage, trained only in the working frame, still fits *a* skeleton into a
    character lying on its side or standing on its head; this head is what tells.
    """

    def __init__(self, width: int, heads: int) -> None:
        super().__init__()
        self.query = nn.Parameter(torch.randn(1, width) * 0.02)
        self.block = Block(width, heads, cross=True, self_attn=False)
        self.norm = nn.LayerNorm(width)
        self.head = nn.Linear(width, 1)

    def forward(self, latents: torch.Tensor) -> torch.Tensor:
        x = self.block(self.query.expand(latents.shape[0], -1, -1), ctx=latents)
        x = self.norm(x[:, 0]).float()
        with torch.autocast(x.device.type, enabled=False):
            return self.head(x)[:, 0]


#: The working frame's left-right reflection (x -> -x), as a diagonal.
MIRROR_X = torch.tensor([-1.0, 1.0, 1.0])


def mirror_bone_points(p: torch.Tensor) -> torch.Tensor:
    """(..., 52, 3) one point per bone, working frame -> the same for the mirror image of the
    shape: reflected (x -> -x), each bone moved to its other-side twin's slot."""
    return p[..., torch.as_tensor(MIRROR, device=p.device), :] * MIRROR_X.to(p)


@dataclass
class BoneOutputs:
    """Decoded fine-stage bone predictions, working/rest frame, normalised units."""

    posed_heads: torch.Tensor  # (B, 52, 3)
    posed_tails: torch.Tensor
    rest_heads: torch.Tensor
    rest_tails: torch.Tensor
    rotations: torch.Tensor  # (B, 52, 3, 3), posed W -> rest

    @classmethod
    def from_raw(cls, out: torch.Tensor) -> BoneOutputs:
        return cls(
            out[..., POSED_HEAD],
            out[..., POSED_TAIL],
            out[..., REST_HEAD],
            out[..., REST_TAIL],
            rotation_from_6d(out[..., ROT6D]),
        )

    def __getitem__(self, index: torch.Tensor | slice) -> BoneOutputs:
        """The predictions of the batch entries ``index``."""
        return BoneOutputs(*(getattr(self, f.name)[index] for f in fields(self)))

    def mirrored(self) -> BoneOutputs:
        """The bones of the shape's mirror image (x -> -x): positions by
        :func:`mirror_bone_points`, each twin's rotation conjugated by the reflection."""
        s = MIRROR_X.to(self.rotations)
        twin = self.rotations[..., torch.as_tensor(MIRROR, device=s.device), :, :]
        return BoneOutputs(
            mirror_bone_points(self.posed_heads),
            mirror_bone_points(self.posed_tails),
            mirror_bone_points(self.rest_heads),
            mirror_bone_points(self.rest_tails),
            s[:, None] * twin * s,
        )

    @staticmethod
    def cat(predictions: Sequence[BoneOutputs]) -> BoneOutputs:
        """The predictions in one batch, one after the other."""
        names = [f.name for f in fields(BoneOutputs)]
        return BoneOutputs(*(torch.cat([getattr(p, name) for p in predictions]) for name in names))

    @staticmethod
    def mean(predictions: Sequence[BoneOutputs]) -> BoneOutputs:
        """The mean of predictions of the same bones, over the list and each one's batch
        (B -> 1; rotations: the nearest rotation to the mean matrix)."""
        every = BoneOutputs.cat(predictions)
        avg = {f.name: getattr(every, f.name).mean(0, keepdim=True) for f in fields(BoneOutputs)}
        return BoneOutputs(**{**avg, "rotations": project_rotation(avg["rotations"])})


class RigModel(nn.Module):
    """Both stages, as shipped in one weights file."""

    def __init__(self, cfg: NetConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg or NetConfig()
        self.coarse = CoarseNet(self.cfg.coarse, self.cfg.coarse_turns)
        c = self.cfg
        self.fine = FineNet(c.fine, c.weight_width, c.weight_heads, c.weight_mlp_ratio)
        self.critic = FrameCritic(c.fine.width, c.fine.heads) if c.critic else None
