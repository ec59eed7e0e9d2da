"""A toy stand-in for the synthetic factory: capsule bodies on the template skeleton.

Each bone is a capsule around its segment (radius by body part); points are bound
fully to their bone. Poses are random joint rotations; the whole character then gets a
random similarity. Returns the factory's batch layout (see splatrig.model.targets), so
the network code can be tested without the factory.
"""

from __future__ import annotations

import numpy as np
import torch

from splatrig import quaternion as Q
from splatrig.model.geometry import random_rotation
from splatrig.skeleton import (
    BONE_NAMES,
    NUM_BONES,
    TEMPLATE_HEADS,
    TEMPLATE_TAILS,
    forward_kinematics,
    skinning_transforms,
)

_RADIUS = np.array(
    [
        0.008
        if "Hand" in n and n[-1].isdigit()
        else 0.12
        if n.startswith(("Hips", "Spine"))
        else 0.09
        if n == "Head"
        else 0.05
        if "Leg" in n
        else 0.035
        for n in BONE_NAMES
    ]
)


def _apply(m: np.ndarray, p: np.ndarray) -> np.ndarray:
    return p @ m[..., :3, :3].swapaxes(-1, -2) + m[..., None, :3, 3]


def capsule_batch(
    batch: int, num_points: int, seed: int = 0, max_angle: float = 0.4
) -> dict[str, torch.Tensor]:
    rng = np.random.default_rng(seed)
    keys = "points normals weights heads tails rest_heads rest_tails rest_points pose_to_rest"
    keys += " canonical_from_input height"
    out: dict[str, list] = {k: [] for k in keys.split()}
    for _ in range(batch):
        size = rng.uniform(0.8, 1.2)
        rh, rt = TEMPLATE_HEADS * size, TEMPLATE_TAILS * size
        length = np.linalg.norm(rt - rh, axis=1) + 2 * _RADIUS * size
        bone = rng.choice(NUM_BONES, size=num_points, p=length * _RADIUS / (length * _RADIUS).sum())
        u = rng.uniform(0, 1, num_points)
        seg = rt - rh
        direction = rng.normal(size=(num_points, 3))
        axis = seg[bone] / np.linalg.norm(seg[bone], axis=1, keepdims=True)
        normal = direction - (direction * axis).sum(1, keepdims=True) * axis
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        rest = rh[bone] + u[:, None] * seg[bone] + _RADIUS[bone, None] * size * normal
        rot = Q.to_matrix(
            Q.from_axis_angle(rng.normal(size=(NUM_BONES, 3)), rng.uniform(0, max_angle, NUM_BONES))
        )
        world = forward_kinematics(rh, rot[None])[0]
        skin = skinning_transforms(rh, world)  # rest -> posed, per bone
        g = np.eye(4)
        g[:3, :3] = (
            random_rotation(1, torch.Generator().manual_seed(int(rng.integers(1 << 31))))[0].double().numpy()
        )
        g[:3, :3] *= rng.uniform(0.3, 3.0)
        g[:3, 3] = rng.normal(size=3)
        to_input = g @ skin  # rest -> input, per bone
        out["points"].append(_apply(to_input[bone], rest[:, None])[:, 0])
        out["normals"].append(
            (to_input[bone, :3, :3] @ normal[..., None])[..., 0] / np.linalg.det(g[:3, :3]) ** (1 / 3)
        )
        out["weights"].append(np.eye(NUM_BONES)[bone])
        out["heads"].append(_apply(to_input, rh[:, None])[:, 0])
        out["tails"].append(_apply(to_input, rt[:, None])[:, 0])
        out["rest_heads"].append(rh)
        out["rest_tails"].append(rt)
        out["rest_points"].append(rest)
        out["pose_to_rest"].append(np.linalg.inv(to_input))
        out["canonical_from_input"].append(np.linalg.inv(g))
        out["height"].append(rest[:, 1].max() - rest[:, 1].min())
    return {k: torch.as_tensor(np.stack(v), dtype=torch.float32) for k, v in out.items()}


class CapsuleGenerator:
    """The factory's ``TorchGenerator`` interface over :func:`capsule_batch`."""

    def __init__(self, asset_path=None, device="cpu") -> None:
        self.device = torch.device(device)

    def sample(
        self, batch_size: int, num_points: int, seed: int | None = None, **variety
    ) -> dict[str, torch.Tensor]:
        return {k: v.to(self.device) for k, v in capsule_batch(batch_size, num_points, seed or 0).items()}
