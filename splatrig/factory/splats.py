"""Factory samples -> capture-like 3D Gaussian splats, with labels kept.

:func:`splatify` turns a batch of :meth:`TorchGenerator.sample` outputs (drawn with
``oversample`` times the wanted points) into splat sets that look like a real 3DGS
capture rather than a clean surface sampling:

* **uneven density**: points are kept with a probability that varies smoothly over
  the body (a random low-frequency field of the rest position), then N are drawn;
* **flat Gaussians** on the surface: two tangent scales matching the local spacing
  (larger where density is low, with noise), a thin scale along the normal;
* **interior splats**: a share moved inside along the normal (labels stay exact: the
  rest point moves along the rest normal by the same depth);
* **floaters**: a share of splats scattered around the character, labelled with the
  weights of a random surface splat (``floater`` marks them so losses can drop them);
* **colours** per part (skin tones, hair colours, garment colours) with noise, and an
  opacity spread (floaters and interior splats fainter on average).

:func:`mesh_to_splats` packs one character as a :class:`splatrig.gaussians.Gaussians`.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from ..gaussians import SH_C0, SH_REST_PER_DEGREE, Gaussians
from .dualquat import apply_dual, blend_dual, matrix_to_quaternion, quaternion_multiply
from .generator import PART_INDEX, PARTS, TorchGenerator

#: Candidate base colours (linear-ish sRGB in 0..1) per part.
_SKIN_TONES = (
    (0.96, 0.80, 0.69),
    (0.89, 0.68, 0.55),
    (0.78, 0.57, 0.42),
    (0.55, 0.38, 0.26),
    (0.36, 0.24, 0.16),
)
_HAIR = ((0.09, 0.07, 0.06), (0.30, 0.19, 0.10), (0.55, 0.38, 0.20), (0.85, 0.72, 0.45), (0.60, 0.25, 0.12))
#: Labels carried through splatify unchanged (per character).
_PER_CHARACTER = (
    "heads",
    "tails",
    "rest_heads",
    "rest_tails",
    "pose_to_rest",
    "pose_to_rest_dq",
    "canonical_from_input",
    "local_rotations",
    "input_scale",
    "height",
    "surface_area",
    "items",
    "pose_kind",
    "stylised",
)


def _part_colours(b: int, g: torch.Generator, device: torch.device) -> torch.Tensor:
    """(B, len(PARTS), 3) base colour of every part for every character."""
    col = torch.rand(b, len(PARTS), 3, generator=g, device=device) * 0.8 + 0.1
    skin = torch.tensor(_SKIN_TONES, device=device)
    hair = torch.tensor(_HAIR, device=device)
    col[:, PART_INDEX["skin"]] = skin[torch.randint(0, len(skin), (b,), generator=g, device=device)]
    col[:, PART_INDEX["hair"]] = hair[torch.randint(0, len(hair), (b,), generator=g, device=device)]
    col[:, PART_INDEX["eye"]] = 0.9
    col[:, PART_INDEX["shoes"]] *= 0.4
    col[:, PART_INDEX["stick"]] = torch.tensor([0.45, 0.30, 0.15], device=device)
    return col


def _smooth_field(x: torch.Tensor, g: torch.Generator, waves: int = 6) -> torch.Tensor:
    """(B, N) random low-frequency field (sum of plane waves, about unit variance) of (B, N, 3)."""
    b = x.shape[0]
    k = torch.randn(b, waves, 3, generator=g, device=x.device) * 4.0  # rad per metre
    phase = 2 * math.pi * torch.rand(b, waves, generator=g, device=x.device)
    return torch.cos(x @ k.transpose(1, 2) + phase[:, None]).sum(-1) * math.sqrt(2.0 / waves)


def _tangent_frame(n: torch.Tensor, g: torch.Generator) -> torch.Tensor:
    """(B, N, 3, 3) rotations whose columns are two random tangents and the normal."""
    r = torch.randn(n.shape, generator=g, device=n.device)
    t1 = torch.nn.functional.normalize(r - (r * n).sum(-1, keepdim=True) * n, dim=-1)
    t2 = torch.linalg.cross(n, t1, dim=-1)
    return torch.stack([t1, t2, n], dim=-1)


@torch.no_grad()
def splatify(
    sample: dict,
    num_splats: int,
    *,
    seed: int | None = None,
    density_contrast: float = 1.0,
    interior_share: float = 0.05,
    floater_share: float = 0.02,
) -> dict:
    """Capture-like splats from a factory sample (see the module docstring).

    Args:
        sample: output of ``TorchGenerator.sample(B, M)`` with M >= ``num_splats``
            (2x is a good oversampling).
        num_splats: N splats per character.
        seed: fixes the random choices.
        density_contrast: strength of the density variation (0 = uniform).
        interior_share / floater_share: shares of interior splats and floaters.

    Returns:
        dict: every per-point key of the sample for the N splats (``points``,
        ``normals``, ``weights``, ``rest_points``, ``rest_normals``, ``part``), the
        per-character keys unchanged, plus splat attributes in the **input** frame:
        ``rotations`` (B, N, 4) w,x,y,z; ``log_scales`` (B, N, 3) (tangent, tangent,
        normal); ``opacity_logits`` (B, N); ``colours`` (B, N, 3) rgb in [0, 1];
        ``floater`` / ``interior`` (B, N) bool.
    """
    pts = sample["points"]
    b, m, _ = pts.shape
    dev = pts.device
    g = torch.Generator(device=dev)
    g.manual_seed(int(seed)) if seed is not None else g.seed()
    if num_splats > m:
        raise ValueError(f"the sample has {m} points, fewer than num_splats={num_splats}")

    # Uneven density: keep N of the M points, weighted by a smooth field.
    density = torch.exp(density_contrast * _smooth_field(sample["rest_points"], g))
    pick = torch.multinomial(density, num_splats, replacement=False, generator=g)  # (B, N)

    def take(x: torch.Tensor) -> torch.Tensor:
        return torch.gather(
            x, 1, pick.reshape(b, num_splats, *([1] * (x.dim() - 2))).expand(-1, -1, *x.shape[2:])
        )

    out = {
        k: take(sample[k]) for k in ("points", "normals", "weights", "rest_points", "rest_normals", "part")
    }
    out |= {k: sample[k] for k in _PER_CHARACTER}
    scale = sample["input_scale"][:, None]
    # Spacing of an even sampling of the kept density, in rest metres.
    spacing = (sample["surface_area"][:, None] / num_splats).sqrt()
    spacing = spacing * (density.mean(1, keepdim=True) / take(density)).sqrt()

    # Interior splats: pushed inside along the normal (rest and posed alike, exact labels).
    interior = torch.rand(b, num_splats, generator=g, device=dev) < interior_share
    depth = torch.where(interior, 0.005 + 0.03 * torch.rand(b, num_splats, generator=g, device=dev), 0.0)
    out["rest_points"] = out["rest_points"] - depth[..., None] * out["rest_normals"]
    out["points"] = out["points"] - (scale * depth)[..., None] * out["normals"]

    # Floaters: scattered about the character, labelled like a random surface splat.
    floater = torch.rand(b, num_splats, generator=g, device=dev) < floater_share
    lo, hi = out["points"].amin(1, keepdim=True), out["points"].amax(1, keepdim=True)
    centre, half = (lo + hi) / 2, (hi - lo) / 2 * 1.15
    junk = centre + half * (2 * torch.rand(b, num_splats, 3, generator=g, device=dev) - 1)
    out["points"] = torch.where(floater[..., None], junk, out["points"])
    cfi = sample["canonical_from_input"]
    canon = out["points"] @ cfi[:, :3, :3].transpose(1, 2) + cfi[:, None, :3, 3]
    dq = sample["pose_to_rest_dq"]
    rest_of_floater = apply_dual(blend_dual(out["weights"], dq, out["weights"].argmax(-1)), canon)
    out["rest_points"] = torch.where(floater[..., None], rest_of_floater, out["rest_points"])
    rand_dir = torch.nn.functional.normalize(torch.randn(b, num_splats, 3, generator=g, device=dev), dim=-1)
    out["normals"] = torch.where(floater[..., None], rand_dir, out["normals"])
    out["rest_normals"] = torch.where(floater[..., None], rand_dir, out["rest_normals"])

    # Shapes: flat discs of the local spacing (input units), oriented on the surface.
    noise = torch.randn(b, num_splats, 3, generator=g, device=dev)
    tangent = torch.log(0.6 * spacing * scale)[..., None] + 0.35 * noise[..., :2]
    normal = tangent.amin(-1, keepdim=True) + math.log(0.08) + 0.3 * noise[..., 2:]
    out["log_scales"] = torch.cat([tangent, normal], -1)
    out["rotations"] = matrix_to_quaternion(_tangent_frame(out["normals"], g))

    # Colours and opacity.
    base = _part_colours(b, g, dev)
    col = torch.gather(base, 1, out["part"][..., None].expand(-1, -1, 3))
    shade = 1 + 0.12 * _smooth_field(out["rest_points"] * 3, g)[..., None]
    col = col * shade + 0.04 * torch.randn(b, num_splats, 3, generator=g, device=dev)
    col = torch.where(floater[..., None], torch.rand(b, num_splats, 3, generator=g, device=dev), col)
    out["colours"] = col.clamp(0, 1)
    u = torch.rand(b, num_splats, generator=g, device=dev)
    opacity = torch.where(floater | interior, 0.05 + 0.5 * u, 0.55 + 0.44 * u)
    out["opacity_logits"] = torch.log(opacity / (1 - opacity))
    out["floater"], out["interior"] = floater, interior
    return out


def sample_splats(
    generator: TorchGenerator, batch_size: int, num_splats: int, *, seed: int, **variety
) -> dict:
    """A batch of capture-like characters: ``num_splats`` splats each, :func:`splatify`'d from
    twice as many area-uniform surface samples (no hand sample: a capture has none)."""
    sample = generator.sample(batch_size, 2 * num_splats, seed=seed, **{**variety, "hand_share": 0.0})
    return splatify(sample, num_splats, seed=seed)


def mesh_to_splats(splats: dict, index: int = 0, *, sh_degree: int = 0, frame: str = "input") -> Gaussians:
    """One character of :func:`splatify` output as :class:`~splatrig.gaussians.Gaussians`.

    Args:
        splats: :func:`splatify` output.
        index: which character of the batch.
        sh_degree: 0 or 1 (degree-1 coefficients are small random view-dependence).
        frame: ``"input"`` (the sample's input frame) or ``"canonical"`` (the posed
            character brought upright by ``canonical_from_input``: Y up, facing +Z, metres).
    """
    means = splats["points"][index].double()
    rot = splats["rotations"][index].double()
    log_scales = splats["log_scales"][index].double()
    if frame == "canonical":
        cfi = splats["canonical_from_input"][index].double()
        s = torch.linalg.det(cfi[:3, :3]).abs().pow(1 / 3)
        means = means @ cfi[:3, :3].T + cfi[:3, 3]
        q = matrix_to_quaternion(cfi[:3, :3] / s)
        rot = quaternion_multiply(q.expand_as(rot), rot)
        log_scales = log_scales + torch.log(s)
    elif frame != "input":
        raise ValueError(f"frame must be 'input' or 'canonical', got {frame!r}")
    colours = splats["colours"][index].double().numpy()
    n = means.shape[0]
    rng = np.random.default_rng(index)
    sh_rest = np.zeros((n, SH_REST_PER_DEGREE[sh_degree], 3), np.float32)
    if sh_degree:
        sh_rest[:] = 0.05 * rng.standard_normal(sh_rest.shape)
    return Gaussians.from_arrays(
        means.numpy(),
        rotations=rot.numpy(),
        log_scales=log_scales.numpy(),
        opacity_logits=splats["opacity_logits"][index].double().numpy(),
        sh_dc=(colours - 0.5) / SH_C0,
        sh_rest=sh_rest,
    )
