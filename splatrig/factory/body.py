"""The anny body in plain torch, from the exported asset (:mod:`splatrig.factory.export`).

Rest shape (MakeHuman A-pose, canonical frame, metres) of a batch of bodies:
``template + (w(phenotype) @ projection) @ phenotype_basis + local_changes @ local_basis``,
with ``w`` anny's phenotype blend weights: a product, per blend shape, of piecewise
linear interpolation weights of each phenotype value between its anchors (extrapolated
linearly outside them).
"""

from __future__ import annotations

import json
import os

import torch
from safetensors import safe_open

from ..errors import SplatrigError
from .export import FORMAT_VERSION

#: Variations of each phenotype, in the order of the mask's columns (anny's order).
VARIATIONS = {
    "race": 3,
    "gender": 2,
    "age": 5,
    "muscle": 3,
    "weight": 3,
    "height": 2,
    "proportions": 2,
    "cupsize": 3,
    "firmness": 3,
}
#: Value of the phenotypes the generator does not vary (anny's default).
NEUTRAL = 0.5


def load_asset(path: str | os.PathLike, device: torch.device | str) -> tuple[dict[str, torch.Tensor], dict]:
    """All tensors of the asset on ``device`` and its decoded labels."""
    try:
        with safe_open(str(path), framework="pt", device="cpu") as f:
            meta = f.metadata() or {}
            if meta.get("splatrig_factory") != FORMAT_VERSION:
                raise SplatrigError(
                    f"not a splatrig factory asset of format {FORMAT_VERSION} (rebuild it with "
                    "splatrig.factory.export.build_asset)",
                    path,
                )
            tensors = {k: f.get_tensor(k).to(device) for k in f.keys()}  # noqa: SIM118
    except OSError as exc:
        raise SplatrigError(f"cannot read factory asset: {exc}", path) from None
    return tensors, json.loads(meta["labels"])


def interpolation_weights(value: torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
    """(B,) values, (n,) increasing anchors -> (B, n) linear interpolation weights.

    Values outside the anchors extrapolate along the first or last segment.
    """
    n = anchors.shape[0]
    hi = torch.searchsorted(anchors, value.contiguous()).clamp(1, n - 1)
    a0, a1 = anchors[hi - 1], anchors[hi]
    alpha = (value - a0) / (a1 - a0)
    out = torch.zeros(value.shape[0], n, dtype=value.dtype, device=value.device)
    out.scatter_(1, (hi - 1)[:, None], (1 - alpha)[:, None])
    out.scatter_(1, hi[:, None], alpha[:, None])
    return out


class BodyModel:
    """Batched rest bodies and bone ends from the asset tensors ``t``."""

    def __init__(self, t: dict[str, torch.Tensor], labels: dict) -> None:
        self.phenotype_labels: list[str] = labels["phenotypes"]
        self.local_labels: list[str] = labels["local_changes"]
        self.template = t["template"].float()
        v = self.template.shape[0]
        self.basis = t["phenotype_basis"].float().reshape(t["phenotype_basis"].shape[0], -1)
        self.projection = t["phenotype_projection"].float()
        self.mask = t["phenotype_mask"].float()
        self.anchors = {k[len("anchor.") :]: a.float() for k, a in t.items() if k.startswith("anchor.")}
        n_local = 2 * len(self.local_labels)
        local = torch.zeros(n_local, v, 3, device=self.template.device)
        local[t["local_shape"].long(), t["local_index"].long()] = t["local_delta"].float()
        self.local_basis = local.reshape(n_local, -1)
        self.head_index, self.head_weight = t["head_index"].long(), t["head_weight"].float()
        self.tail_index, self.tail_weight = t["tail_index"].long(), t["tail_weight"].float()

    def phenotype_weights(self, phenotype: torch.Tensor) -> torch.Tensor:
        """(B, 6) phenotype values (``phenotype_labels`` order) -> (B, 624) blend weights."""
        b = phenotype.shape[0]
        columns = []
        for name, n in VARIATIONS.items():
            if name == "race":
                columns.append(phenotype.new_full((b, n), 1.0 / n))
                continue
            if name in self.phenotype_labels:
                value = phenotype[:, self.phenotype_labels.index(name)]
            else:
                value = phenotype.new_full((b,), NEUTRAL)
            columns.append(interpolation_weights(value, self.anchors[name]))
        phens = torch.cat(columns, dim=1)  # (B, 26)
        if phens.shape[1] != self.mask.shape[1]:
            raise SplatrigError(f"phenotype mask has {self.mask.shape[1]} columns, expected {phens.shape[1]}")
        return torch.prod(phens[:, None, :] * self.mask + (1 - self.mask), dim=-1)

    def rest_vertices(self, phenotype: torch.Tensor, local_changes: torch.Tensor) -> torch.Tensor:
        """(B, V, 3) A-pose rest vertices (metres, canonical frame).

        Args:
            phenotype: (B, 6) phenotype values (0..1, extrapolation allowed).
            local_changes: (B, L) signed local-change values (``local_labels`` order).
        """
        coeff = self.phenotype_weights(phenotype) @ self.projection
        local = torch.stack([local_changes.clamp_min(0), (-local_changes).clamp_min(0)], dim=-1).flatten(1)
        offset = coeff @ self.basis + local @ self.local_basis
        return self.template + offset.reshape(phenotype.shape[0], -1, 3)

    def bone_ends(self, vertices: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, V, 3) vertices -> (B, 52, 3) heads and tails (means of vertex sets)."""
        heads = (vertices[:, self.head_index] * self.head_weight[..., None]).sum(2)
        tails = (vertices[:, self.tail_index] * self.tail_weight[..., None]).sum(2)
        return heads, tails
