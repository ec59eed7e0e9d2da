"""The Gaussian-splat data model.

A :class:`Gaussians` holds N splats as float32 numpy arrays:

* ``means`` (N, 3): centres, in the file's frame and units.
* ``rotations`` (N, 4): quaternions **w, x, y, z**, as stored (not necessarily unit
  length; use :meth:`Gaussians.unit_rotations`).
* ``log_scales`` (N, 3): natural-log standard deviations along the local axes.
* ``opacity_logits`` (N,): opacity before the sigmoid.
* ``sh_dc`` (N, 3): degree-0 SH colour coefficients (``rgb = 0.5 + C0 * sh_dc``).
* ``sh_rest`` (N, K, 3): higher SH coefficients, K = (degree+1)² − 1 ∈ {0, 3, 8, 15},
  band-major with the colour channel innermost (the PLY stores them channel-major).
* ``extra``: any other per-splat properties of the file, carried through untouched.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

SH_C0 = 0.28209479177387814


@dataclass
class Gaussians:
    means: np.ndarray
    rotations: np.ndarray
    log_scales: np.ndarray
    opacity_logits: np.ndarray
    sh_dc: np.ndarray
    sh_rest: np.ndarray
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.means.shape[0])

    @property
    def sh_degree(self) -> int:
        return {0: 0, 3: 1, 8: 2, 15: 3}[self.sh_rest.shape[1]]
