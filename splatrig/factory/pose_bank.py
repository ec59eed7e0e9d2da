"""A bank of natural poses: motion-capture frames retargeted onto the Mixamo-52 skeleton.

Frames are spread evenly over every clip (same count per clip), retargeted with
:func:`splatrig.retarget.retarget` (local rotations relative to the T-pose), and stored
in the factory asset as ``(M, 52, 4)`` quaternions (w, x, y, z). Bones a source does not
drive (CMU has no fingers) keep identity; the generator gives those random values.
"""

from __future__ import annotations

import math
import os
import warnings
from pathlib import Path

import numpy as np

from ..bvh import load_bvh
from ..errors import SplatrigError
from ..retarget import retarget


def build_pose_bank(motions_dir: str | os.PathLike, frames: int = 2000) -> np.ndarray:
    """(M <= frames, 52, 4) float32 local-rotation quaternions from the ``*.bvh`` under a folder."""
    files = sorted(Path(motions_dir).rglob("*.bvh"))
    if not files:
        raise SplatrigError("no .bvh files found", motions_dir)
    per_clip = max(1, math.ceil(frames / len(files)))
    bank = []
    for file in files:
        motion = load_bvh(file)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            clip = retarget(motion)
        # Skip the reference frame 0 (a T-pose in CMU clips): evenly spaced after it.
        pick = np.linspace(1, clip.num_frames - 1, per_clip).round().astype(np.int64)
        bank.append(clip.local_quats[np.unique(pick.clip(0, clip.num_frames - 1))])
    return np.concatenate(bank)[:frames].astype(np.float32)
