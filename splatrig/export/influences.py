"""Per-point bone influences reduced to what engines and GPU viewers take: the top 4.

glTF ``JOINTS_0``/``WEIGHTS_0``, Spark's ``SplatSkinning`` and most game engines take
at most four bones per vertex. A rig stores up to eight (:mod:`splatrig.rigfile`); this
module keeps the four largest and renormalises them, once, for every exporter.
"""

from __future__ import annotations

import numpy as np

from ..rigfile import Rig

MAX_INFLUENCES = 4


def top_influences(rig: Rig, k: int = MAX_INFLUENCES) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` largest weights of every point, sorted descending and renormalised.

    Returns:
        indices (N, k) uint8 bone indices (0..51); unused slots hold bone 0,
        weights (N, k) float32, each row summing to 1 (to float32 rounding); unused
        slots hold 0.
    """
    idx = np.asarray(rig.weight_indices, dtype=np.int64)
    val = np.asarray(rig.weight_values, dtype=np.float64)
    n, have = idx.shape
    if have < k:
        idx = np.concatenate([idx, np.zeros((n, k - have), dtype=np.int64)], axis=1)
        val = np.concatenate([val, np.zeros((n, k - have))], axis=1)
    order = np.argsort(-val, axis=1, kind="stable")[:, :k]
    idx = np.take_along_axis(idx, order, axis=1)
    val = np.take_along_axis(val, order, axis=1)
    val /= val.sum(axis=1, keepdims=True)
    idx[val == 0] = 0
    weights = val.astype(np.float32)
    # Put the float32 rounding residue on the largest weight so each row sums to 1.
    weights[:, 0] += np.float32(1.0) - weights.sum(axis=1, dtype=np.float32)
    return idx.astype(np.uint8), weights
