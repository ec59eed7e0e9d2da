"""Is the input humanoid enough to rig? Checks of the shape and of the predicted skeleton in it.

The network always predicts a skeleton, also for a ball or a box; what tells the cases apart:

* ``flatness``: the shape's smallest over its largest principal spread (PCA of the shape
  points). A plane is near 0; a ball or a box is near 1; bodies in any pose lie between.
* ``coverage``: share of the 22 body bones (finger joints left out) whose midpoint has a shape
  point within 8 % of the predicted skeleton's height. A humanoid has limbs where its arm and
  leg bones are; a ball or a box leaves several predicted bones in empty space.

Thresholds were set with the first (CPU-trained) network on the 7 real characters of the
evaluation set and the bundled character. With the shipped `gpu-2` network these give
flatness 0.105-0.48 and coverage ≥ 0.91, against a sphere and a cube (flatness ≥ 0.98,
coverage 0.77) and a plane (flatness 0.008), which are refused. A pole (cylinder), a
capsule, a car-like box and a torus now pass (coverage 0.82-1.0: the network fits a thin
skeleton inside a pole): the check refuses the obvious cases, it does not certify a body.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import SplatrigError
from ..rigfile import Rig
from ..skeleton import BONE_NAMES

MIN_FLATNESS = 0.03
MAX_FLATNESS = 0.8
MIN_COVERAGE = 0.66
#: Bones whose place must hold some of the shape: all but the finger joints.
BODY_BONES = [i for i, n in enumerate(BONE_NAMES) if "Hand" not in n or n.endswith("Hand")]
SAMPLE = 4096


@dataclass(frozen=True)
class HumanoidFit:
    flatness: float
    coverage: float

    def reason(self) -> str:
        """Why the input is refused ("" when it passes)."""
        why = []
        if self.flatness < MIN_FLATNESS:
            why.append(f"it is flat (thickness {self.flatness:.3f} of its size < {MIN_FLATNESS})")
        if self.flatness > MAX_FLATNESS:
            why.append(
                f"it is as wide as it is tall in every direction ({self.flatness:.2f} > {MAX_FLATNESS})"
            )
        if self.coverage < MIN_COVERAGE:
            why.append(
                f"only {self.coverage:.0%} of the predicted body bones have geometry around them "
                f"(need {MIN_COVERAGE:.0%})"
            )
        return "; ".join(why)

    @property
    def ok(self) -> bool:
        return not self.reason()


def humanoid_fit(points: np.ndarray, rig: Rig, seed: int = 0) -> HumanoidFit:
    """Score (N, 3) input-frame shape points against ``rig``'s predicted skeleton."""
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) > SAMPLE:
        pts = pts[np.random.default_rng(seed).choice(len(pts), SAMPLE, replace=False)]
    spread = np.linalg.svd(pts - pts.mean(0), compute_uv=False)
    flatness = float(spread[-1] / max(spread[0], 1e-12))
    heads, tails = np.asarray(rig.heads, np.float64), np.asarray(rig.tails, np.float64)
    # The rest skeleton's height, brought back to the input's units.
    scale = float(np.linalg.norm(np.asarray(rig.canonical_from_input)[:3, :3], axis=0).mean())
    height = float(np.ptp(np.concatenate([rig.rest_heads, rig.rest_tails])[:, 1])) / max(scale, 1e-12)
    mids = 0.5 * (heads + tails)[BODY_BONES]
    near = np.linalg.norm(pts[:, None] - mids[None], axis=-1).min(0) < 0.08 * height
    return HumanoidFit(flatness=flatness, coverage=float(near.mean()))


def require_humanoid(points: np.ndarray, rig: Rig, path: str | None = None) -> HumanoidFit:
    """:func:`humanoid_fit`, raising :class:`SplatrigError` (naming ``path``) when it fails."""
    fit = humanoid_fit(points, rig)
    if not fit.ok:
        raise SplatrigError(f"does not look like a humanoid, refusing to rig it: {fit.reason()}", path)
    return fit
