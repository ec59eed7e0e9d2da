"""The rig file: everything needed to animate one character.

Format (``*.rig.safetensors``): a safetensors file (no pickle) whose tensors are

====================  ===========  ==============================================
name                  shape        meaning
====================  ===========  ==============================================
``heads``             (52, 3) f32  bone heads in the **input's** frame and units
``tails``             (52, 3) f32  bone tails in the input's frame
``pose_to_rest``      (52, 4, 4)   per bone, rigid (+uniform scale) map from the
                      f32          input pose to the canonical T-pose rest
``weight_indices``    (N, k) i32   the k ≤ 8 bones influencing each point
``weight_values``     (N, k) f32   their weights (each row sums to 1)
``canonical_from_     (4, 4) f32   the global similarity input → canonical frame
input``
====================  ===========  ==============================================

and whose string metadata holds ``format`` (``"splatrig-rig"``), ``version``,
``bone_names`` and ``parents`` (JSON lists, must equal Mixamo-52 of
:mod:`splatrig.skeleton`), ``units`` (e.g. ``"m"`` or ``"unknown"``), ``up_axis`` (the
input's, e.g. ``"+Y"``) and ``source`` (the input file the rig was made for).
Rest-pose heads/tails are derived: ``rest_head_b = pose_to_rest_b · head_b``.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import numpy as np

from .atomic import atomic_path
from .errors import SplatrigError
from .skeleton import BONE_NAMES, NUM_BONES, PARENTS

FORMAT = "splatrig-rig"
VERSION = 1
MAX_INFLUENCES = 8
#: The tensors of a rig file, named as the Rig fields that hold them.
TENSORS = ("heads", "tails", "pose_to_rest", "weight_indices", "weight_values", "canonical_from_input")


def _apply(m: np.ndarray, p: np.ndarray) -> np.ndarray:
    return np.einsum("...ij,...j->...i", m[..., :3, :3], p) + m[..., :3, 3]


@dataclass
class Rig:
    """A character's Mixamo-52 rig. Shapes as in the module docstring."""

    heads: np.ndarray
    tails: np.ndarray
    pose_to_rest: np.ndarray
    weight_indices: np.ndarray
    weight_values: np.ndarray
    canonical_from_input: np.ndarray = field(default_factory=lambda: np.eye(4, dtype=np.float32))
    units: str = "unknown"
    up_axis: str = "unknown"
    source: str = ""

    def __post_init__(self) -> None:
        self.validate()

    @property
    def num_points(self) -> int:
        return int(self.weight_indices.shape[0])

    @property
    def rest_heads(self) -> np.ndarray:
        """(52, 3) bone heads in the canonical T-pose rest."""
        return _apply(self.pose_to_rest, self.heads)

    @property
    def rest_tails(self) -> np.ndarray:
        """(52, 3) bone tails in the canonical T-pose rest."""
        return _apply(self.pose_to_rest, self.tails)

    def input_direction(self, canonical: np.ndarray) -> np.ndarray:
        """(3,) unit direction of the input's frame that the rig turns into the (3,)
        ``canonical`` one: ``conventions.UP`` gives the input's up as rigged,
        ``conventions.FORWARD`` the way the character was found to face."""
        v = self.canonical_from_input[:3, :3].astype(np.float64).T @ np.asarray(canonical, np.float64)
        return v / np.linalg.norm(v)

    def dense_weights(self) -> np.ndarray:
        """(N, 52) float32 weights."""
        dense = np.zeros((self.num_points, NUM_BONES), dtype=np.float32)
        np.add.at(dense, (np.arange(self.num_points)[:, None], self.weight_indices), self.weight_values)
        return dense

    def validate(self, path: str | os.PathLike | None = None) -> None:
        """Raise :class:`SplatrigError` (naming ``path``) on any inconsistency."""

        def need(ok: bool, msg: str) -> None:
            if not ok:
                raise SplatrigError(f"invalid rig: {msg}", path)

        for name, shape in (
            ("heads", (NUM_BONES, 3)),
            ("tails", (NUM_BONES, 3)),
            ("pose_to_rest", (NUM_BONES, 4, 4)),
            ("canonical_from_input", (4, 4)),
        ):
            a = np.asarray(getattr(self, name))
            need(a.shape == shape, f"{name} has shape {a.shape}, expected {shape}")
            need(bool(np.isfinite(a).all()), f"{name} has NaN or Inf")
        idx, val = np.asarray(self.weight_indices), np.asarray(self.weight_values)
        need(
            idx.ndim == 2 and val.shape == idx.shape,
            f"weight_indices {idx.shape} and weight_values {val.shape} differ",
        )
        need(
            1 <= idx.shape[1] <= MAX_INFLUENCES,
            f"{idx.shape[1]} influences per point (1..{MAX_INFLUENCES} allowed)",
        )
        need(np.issubdtype(idx.dtype, np.integer), f"weight_indices has dtype {idx.dtype}, expected integers")
        need(idx.size == 0 or (idx.min() >= 0 and idx.max() < NUM_BONES), "weight_indices outside 0..51")
        need(
            bool(np.isfinite(val).all()) and (val.size == 0 or val.min() >= 0),
            "weights are negative or not finite",
        )
        need(bool(np.allclose(val.sum(axis=1), 1.0, atol=1e-3)), "weights of a point do not sum to 1")


def save_rig(rig: Rig, path: str | os.PathLike) -> None:
    """Write ``rig`` atomically to ``path`` (``*.rig.safetensors``)."""
    from safetensors.numpy import save_file

    rig.validate(path)
    tensors = {
        k: np.ascontiguousarray(getattr(rig, k), dtype=np.int32 if k == "weight_indices" else np.float32)
        for k in TENSORS
    }
    meta = {
        "format": FORMAT,
        "version": str(VERSION),
        "bone_names": json.dumps(list(BONE_NAMES)),
        "parents": json.dumps(PARENTS.tolist()),
        "units": rig.units,
        "up_axis": rig.up_axis,
        "source": rig.source,
    }
    with atomic_path(path) as tmp:
        save_file(tensors, str(tmp), metadata=meta)


def load_rig(path: str | os.PathLike) -> Rig:
    """Read and validate a rig file; errors name ``path``."""
    from safetensors import SafetensorError, safe_open

    try:
        with safe_open(os.fspath(path), framework="numpy") as f:
            meta = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118 (safe_open is not a dict)
    except FileNotFoundError:
        raise SplatrigError("no such rig file", path) from None
    except (SafetensorError, OSError, ValueError) as e:
        raise SplatrigError(f"not a readable rig file ({e})", path) from None
    if meta.get("format") != FORMAT:
        raise SplatrigError(f"not a splatrig rig (format={meta.get('format')!r})", path)
    try:
        names, parents = json.loads(meta["bone_names"]), json.loads(meta["parents"])
    except (KeyError, json.JSONDecodeError) as e:
        raise SplatrigError(f"rig metadata is missing or broken ({e})", path) from None
    if names != list(BONE_NAMES) or parents != PARENTS.tolist():
        raise SplatrigError("rig bones are not the Mixamo-52 skeleton in splatrig's order", path)
    missing = set(TENSORS) - set(tensors)
    if missing:
        raise SplatrigError(f"rig lacks tensors {sorted(missing)}", path)
    try:
        return Rig(
            **{k: tensors[k] for k in TENSORS},
            units=meta.get("units", "unknown"),
            up_axis=meta.get("up_axis", "unknown"),
            source=meta.get("source", ""),
        )
    except SplatrigError as e:
        raise SplatrigError(e.problem, path) from None
