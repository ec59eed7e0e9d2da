"""Colourings of splats and bones by the rig: weight heat map, dominant bone.

All colours are float32 RGB in [0, 1], shape (N, 3).
"""

from __future__ import annotations

import colorsys

import numpy as np

from splatrig.skeleton import NUM_BONES

#: Heat-map control points (weight, R, G, B): blue -> cyan -> yellow -> red.
_HEAT = np.array(
    [
        (0.00, 0.20, 0.24, 0.62),
        (0.25, 0.00, 0.55, 0.90),
        (0.50, 0.10, 0.85, 0.55),
        (0.75, 0.95, 0.85, 0.10),
        (1.00, 0.90, 0.10, 0.05),
    ],
    dtype=np.float32,
)


def heat(values: np.ndarray) -> np.ndarray:
    """(N,) weights in [0, 1] -> (N, 3) heat-map colours (0 blue, 1 red)."""
    v = np.clip(np.asarray(values, dtype=np.float32), 0.0, 1.0)
    return np.stack([np.interp(v, _HEAT[:, 0], _HEAT[:, c]) for c in (1, 2, 3)], axis=-1).astype(np.float32)


def bone_palette() -> np.ndarray:
    """(52, 3) distinct colours, one per bone (hues spaced by the golden ratio)."""
    hues = (np.arange(NUM_BONES) * 0.618033988749895) % 1.0
    return np.array(
        [colorsys.hsv_to_rgb(h, 0.75 if i % 2 else 0.55, 0.95) for i, h in enumerate(hues)], dtype=np.float32
    )


def dominant_bone(weight_indices: np.ndarray, weight_values: np.ndarray) -> np.ndarray:
    """(N,) index of the bone with the largest weight of each point (top-k rows (N, k))."""
    return weight_indices[np.arange(weight_indices.shape[0]), np.argmax(weight_values, axis=1)]


def dominant_colors(weight_indices: np.ndarray, weight_values: np.ndarray) -> np.ndarray:
    """(N, 3) colour of each point's dominant bone, from :func:`bone_palette`."""
    return bone_palette()[dominant_bone(weight_indices, weight_values)]


def bone_weight(weight_indices: np.ndarray, weight_values: np.ndarray, bone: int) -> np.ndarray:
    """(N,) weight of ``bone`` for each point, from top-k rows (N, k)."""
    return np.where(weight_indices == bone, weight_values, 0.0).sum(axis=1).astype(np.float32)
