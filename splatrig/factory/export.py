"""Export, once, what the torch generator needs from ``anny`` into one compact asset.

The asset (``.safetensors``, a few tens of MB) lets training depend on torch alone: no
``anny``, no ``warp``. Everything in it is in splatrig's **canonical frame** (+Y up,
facing +Z, left = +X) and in **metres**; anny stores ``(x, -z, y)`` of that frame
(Z up, facing -Y), converted once here by :func:`anny_to_canonical`. The body is in
MakeHuman's base **A-pose**; the generator converts it to the T-pose rest.

Tensors (V = 19,158 base vertices, J = 52 bones in :data:`splatrig.skeleton.BONE_NAMES`
order, R = phenotype basis rank):

* ``template`` (V, 3) f32: base mesh, A-pose.
* ``phenotype_basis`` (R, V, 3) f16 and ``phenotype_projection`` (624, R) f32: rest
  offsets ``(w @ projection) @ basis`` for the anny phenotype blend weights ``w``
  (``phenotype_mask`` (624, 26) and ``anchor.<name>`` give ``w`` from the 6 phenotype
  values; see :mod:`splatrig.factory.body`). A PCA truncation of anny's exact basis
  over the phenotype box the generator samples (error printed by :func:`build_asset`).
* ``local_index`` (nnz,) i16 (vertex index), ``local_shape`` (nnz,) i16,
  ``local_delta`` (nnz, 3) f16: sparse local-change blend shapes, 2 per label
  (``+`` then ``-`` direction); labels in the metadata.
* ``skin_faces`` (F, 3) i16: skin triangles (``body`` group plus eyes; helper
  geometry removed). ``skin_region`` (F,) u8: 0 body, 1 eye.
* ``weight_index`` / ``weight_value`` (V, 6) u8 / f16: normalised skin weights.
* ``head_index`` / ``head_weight``, ``tail_index`` / ``tail_weight`` (J, K): bone-end
  regressors (mean of vertex sets, padded with weight 0).
* per proxy ``p`` (``proxy<k>.*``): ``bind_index`` (P, 3) i16, ``bind_weight`` (P, 3)
  f32, ``offset`` (P, 3) f32 metres, ``scale_ref`` (3, 2) i16, ``scale_dist`` (3,) f32
  metres, ``faces`` (Fp, 3) i16, ``hidden_faces`` (H,) i16 skin faces it hides,
  ``weight_index`` / ``weight_value`` (P, 8): inherited weights (top 8, renormalised).
* ``pose_bank`` (M, J, 4) f16: local rotations (w, x, y, z quaternions relative to the
  T-pose) of motion-capture frames, when motions were given.

Metadata (safetensors string map): ``splatrig_factory`` (format version), ``labels``
(JSON: local-change labels, proxy names/categories, phenotype labels, bone names).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import save_file

from ..atomic import atomic_path
from ..errors import SplatrigError
from ..skeleton import BONE_INDEX, MIXAMO_PREFIX, NUM_BONES
from .mhclo import find_proxies, inherit_weights, load_proxy
from .pose_bank import build_pose_bank

FORMAT_VERSION = "1"
#: Default location of the asset (an ignored folder of the repository).
DEFAULT_ASSET = Path(__file__).resolve().parents[2] / "runs" / "factory_asset.safetensors"
#: Phenotype box the PCA truncation is fitted on (and the generator samples from). Beyond it
#: bodies degenerate (e.g. low weight + low muscle + low height is skeletal; height 1.3 is 2.8 m).
PHENOTYPE_RANGE = {
    "gender": (0.0, 1.0),
    "age": (0.0, 1.0),
    "muscle": (-0.1, 1.2),
    "weight": (-0.1, 1.3),
    "height": (-0.1, 1.15),
    "proportions": (-0.3, 1.3),
}
#: Local changes that only move facial detail (no effect on rigging): left out.
_FACE_DETAIL_PREFIXES = (
    "l-ear",
    "r-ear",
    "eyebrows",
    "l-eye",
    "r-eye",
    "nose",
    "mouth",
    "chin",
    "l-cheek",
    "r-cheek",
    "forehead",
    "nipple",
    "breast-point",
    "bulge",
    "pelvis-tone",
    "stomach-navel",
)
#: Skin groups of the MakeHuman base mesh, with their region code.
SKIN_GROUPS = {"body": 0, "helper-l-eye": 1, "helper-r-eye": 1}
#: Bone weights kept per proxy vertex (inherited ones have up to 18 non-zeros).
PROXY_WEIGHTS = 8
#: Components of the phenotype basis are kept until the worst vertex error is below this (m).
PHENOTYPE_TOLERANCE = 5e-4


#: The team's shared data (proxies, motions) beside the repository.
SHARED_DATA = Path(__file__).resolve().parents[3] / "shared" / "data"


def build_default_asset(path: str | os.PathLike = DEFAULT_ASSET) -> Path:
    """:func:`build_asset` with the shared proxies and CMU motions (where present)."""
    proxies, motions = SHARED_DATA / "proxies", SHARED_DATA / "motions" / "cmu"
    return build_asset(
        path,
        proxies_dir=proxies if proxies.exists() else None,
        motions_dir=motions if motions.exists() else None,
    )


def anny_to_canonical(a: torch.Tensor) -> torch.Tensor:
    """(..., 3) anny coordinates (Z up, facing -Y) -> canonical (+Y up, facing +Z)."""
    return torch.stack([a[..., 0], a[..., 2], -a[..., 1]], dim=-1)


def _read_base_obj(path: Path) -> tuple[dict[str, list[list[int]]], int]:
    """Faces of each group of the MakeHuman ``base.obj`` (0-based indices), and V."""
    groups: dict[str, list[list[int]]] = {}
    group = ""
    n_vertices = 0
    with open(path) as f:
        for line in f:
            if line.startswith("v "):
                n_vertices += 1
            elif line.startswith("g "):
                group = line.split()[1]
            elif line.startswith("f "):
                groups.setdefault(group, []).append([int(t.split("/")[0]) - 1 for t in line.split()[1:]])
    return groups, n_vertices


def _triangles(faces: list[list[int]]) -> np.ndarray:
    return np.array([[f[0], f[k], f[k + 1]] for f in faces for k in range(1, len(f) - 1)], dtype=np.int64)


def _bone_order(anny_labels: list[str]) -> np.ndarray:
    """splatrig index of each anny bone."""
    order = np.zeros(len(anny_labels), dtype=np.int64)
    for i, label in enumerate(anny_labels):
        if not label.startswith(MIXAMO_PREFIX) or label[len(MIXAMO_PREFIX) :] not in BONE_INDEX:
            raise SplatrigError(f"anny bone {label!r} is not a Mixamo-52 bone")
        order[i] = BONE_INDEX[label[len(MIXAMO_PREFIX) :]]
    if len(set(order.tolist())) != NUM_BONES:
        raise SplatrigError(f"anny's Mixamo rig has {len(anny_labels)} bones, expected {NUM_BONES}")
    return order


def _regressors(rig: dict, groups: dict[str, list[list[int]]]) -> dict[str, np.ndarray]:
    """Padded (J, K) vertex index sets and weights of every bone's head and tail."""
    out: dict[str, np.ndarray] = {}
    for end in ("head", "tail"):
        sets: list[list[int]] = [[] for _ in range(NUM_BONES)]
        for label, bone in rig["bones"].items():
            spec = bone[end]
            if spec["strategy"] == "MEAN":
                idx = list(spec["vertex_indices"])
            elif spec["strategy"] == "CUBE":
                idx = sorted({v for face in groups[spec["cube_name"]] for v in face})
            elif spec["strategy"] == "VERTEX":
                idx = [spec["vertex_index"]]
            else:
                raise SplatrigError(f"unknown bone-end strategy {spec['strategy']!r} for {label}")
            sets[BONE_INDEX[label[len(MIXAMO_PREFIX) :]]] = idx
        k = max(len(s) for s in sets)
        index = np.zeros((NUM_BONES, k), dtype=np.int64)
        weight = np.zeros((NUM_BONES, k), dtype=np.float32)
        for b, s in enumerate(sets):
            index[b, : len(s)] = s
            weight[b, : len(s)] = 1.0 / len(s)
        out[f"{end}_index"], out[f"{end}_weight"] = index, weight
    return out


def _top_weights(dense: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """(P, J) weights -> the (P, k) largest (indices, renormalised values)."""
    index = np.argsort(-dense, axis=1)[:, :k]
    value = np.take_along_axis(dense, index, axis=1)
    return index, value / value.sum(axis=1, keepdims=True)


def _phenotype_samples(n: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    lo = torch.tensor([r[0] for r in PHENOTYPE_RANGE.values()], dtype=torch.float64)
    hi = torch.tensor([r[1] for r in PHENOTYPE_RANGE.values()], dtype=torch.float64)
    return lo + (hi - lo) * torch.rand(n, len(PHENOTYPE_RANGE), generator=g, dtype=torch.float64)


def build_asset(
    path: str | os.PathLike = DEFAULT_ASSET,
    proxies_dir: str | os.PathLike | None = None,
    motions_dir: str | os.PathLike | None = None,
    verbose: bool = True,
) -> Path:
    """Build the generator asset from the installed ``anny`` (needs ``pip install anny``).

    Args:
        path: output ``.safetensors`` (written atomically).
        proxies_dir: folder of MakeHuman proxies (``<category>/<item>/<item>.mhclo``), or
            None for bare bodies only.
        motions_dir: folder of ``.bvh`` clips for the pose bank
            (:func:`splatrig.factory.pose_bank.build_pose_bank`), or None for none.
        verbose: print sizes and the phenotype truncation error.

    Returns:
        The written path.
    """
    try:
        import anny
        from anny.models.phenotype import make_phenotype_anchors, phenotype_blendshape_weights
    except ImportError:
        raise SplatrigError(
            "building the factory asset needs anny: pip install 'splatrig[factory]'"
        ) from None

    model = anny.Anny(rig="mixamo", topology="makehuman", local_changes="all", extrapolate_phenotypes=True)
    root = Path(anny.__file__).parent / "data" / "mpfb2"
    groups, n_vertices = _read_base_obj(root / "3dobjs" / "base.obj")
    if n_vertices != model.template_vertices.shape[0]:
        raise SplatrigError(f"base.obj has {n_vertices} vertices, anny {model.template_vertices.shape[0]}")
    tensors: dict[str, torch.Tensor] = {}
    template = anny_to_canonical(model.template_vertices.double())
    tensors["template"] = template.float()

    # Phenotype basis: PCA of anny's exact compact basis over the sampled phenotype box.
    n_pheno = model.phenotype_blendshape_projection.shape[1]
    basis = anny_to_canonical(model.blendshapes[:n_pheno].double())  # (K, V, 3)
    projection = model.phenotype_blendshape_projection.double()  # (624, K)
    mask = model.stacked_phenotype_blend_shapes_mask.double()
    anchors = make_phenotype_anchors(torch.float64)
    labels = list(model.phenotype_labels)
    if labels != list(PHENOTYPE_RANGE):
        raise SplatrigError(f"unexpected anny phenotype labels {labels}")
    samples = _phenotype_samples(4096, seed=0)
    coeffs = phenotype_blendshape_weights(samples, labels, anchors, mask, extrapolate=True) @ projection
    mean = coeffs.mean(0)
    _, _, vt = torch.linalg.svd(coeffs - mean, full_matrices=False)
    flat = basis.reshape(n_pheno, -1)
    check = coeffs[:256]
    exact = check @ flat
    for rank in range(8, n_pheno + 1, 4):
        v = vt[:rank].T  # (K, R)
        approx = mean @ flat + ((check - mean) @ v) @ (v.T @ flat)
        err = (approx - exact).reshape(len(check), -1, 3).norm(dim=-1).max().item()
        if err < PHENOTYPE_TOLERANCE:
            break
    reduced_basis = (v.T @ flat).reshape(rank, -1, 3)
    # rest = template' + (w @ projection @ v) @ reduced_basis, template' absorbing the mean residual.
    tensors["template"] = (template + (mean @ flat - (mean @ v) @ (v.T @ flat)).reshape(-1, 3)).float()
    tensors["phenotype_basis"] = reduced_basis.half()
    tensors["phenotype_projection"] = (projection @ v).float()
    tensors["phenotype_mask"] = mask.to(torch.uint8)
    for name, a in anchors.items():
        tensors[f"anchor.{name}"] = a.float()

    # Local changes (anny: blend shapes ``+`` then ``-`` per label), sparse.
    local_labels = [lab for lab in model.local_change_labels if not lab.startswith(_FACE_DETAIL_PREFIXES)]
    rows = [n_pheno + 2 * model.local_change_labels.index(lab) + s for lab in local_labels for s in (0, 1)]
    local = anny_to_canonical(model.blendshapes[rows].double())  # (L, V, 3)
    nz = local.abs().amax(-1) > 1e-6
    shape_id, vertex_id = torch.nonzero(nz, as_tuple=True)
    tensors["local_index"] = vertex_id.short()
    tensors["local_shape"] = shape_id.short()
    tensors["local_delta"] = local[shape_id, vertex_id].half()

    # Skin faces.
    skin, region = [], []
    for group, code in SKIN_GROUPS.items():
        tri = _triangles(groups[group])
        skin.append(tri)
        region.append(np.full(len(tri), code, dtype=np.uint8))
    skin_faces = np.concatenate(skin)
    tensors["skin_faces"] = torch.from_numpy(skin_faces).short()
    tensors["skin_region"] = torch.from_numpy(np.concatenate(region))

    # Skin weights, in splatrig's bone order, normalised.
    order = _bone_order(list(model.bone_labels))
    w_index = torch.from_numpy(order)[model.vertex_bone_indices.long()]
    w_value = model.vertex_bone_weights.double().clamp_min(0.0)
    w_value = w_value / w_value.sum(1, keepdim=True)
    tensors["weight_index"], tensors["weight_value"] = w_index.to(torch.uint8), w_value.half()
    dense = torch.zeros(n_vertices, NUM_BONES, dtype=torch.float64)
    dense.scatter_add_(1, w_index, w_value)
    dense_np = dense.numpy()

    with open(root / "rigs" / "standard" / "rig.mixamo.json") as f:
        rig = json.load(f)
    for key, a in _regressors(rig, groups).items():
        tensors[key] = torch.from_numpy(a)
    _check_regressors(model, tensors, order)

    proxies = []
    if proxies_dir is not None:
        files = find_proxies(proxies_dir)
        if not files:
            raise SplatrigError("no <category>/<item>/<item>.mhclo proxies found", proxies_dir)
        skin_set = skin_faces
        for k, file in enumerate(files):
            proxy = load_proxy(file, n_vertices)
            hidden = np.isin(skin_set, proxy.delete_verts).any(axis=1)
            idx, val = _top_weights(inherit_weights(proxy, dense_np), PROXY_WEIGHTS)
            arrays = {
                "bind_index": proxy.bind_index.astype(np.int16),
                "bind_weight": proxy.bind_weight.astype(np.float32),
                "offset": proxy.offset.astype(np.float32),
                "scale_ref": proxy.scale_ref.astype(np.int16),
                "scale_dist": proxy.scale_dist.astype(np.float32),
                "faces": proxy.faces.astype(np.int16),
                "hidden_faces": np.nonzero(hidden)[0].astype(np.int16),
                "weight_index": idx.astype(np.uint8),
                "weight_value": val.astype(np.float16),
            }
            for key, a in arrays.items():
                tensors[f"proxy{k}.{key}"] = torch.from_numpy(np.ascontiguousarray(a))
            proxies.append({"name": proxy.name, "category": proxy.category, "file": file.name})

    if motions_dir is not None:
        tensors["pose_bank"] = torch.from_numpy(build_pose_bank(motions_dir)).half()

    meta = {
        "splatrig_factory": FORMAT_VERSION,
        "labels": json.dumps(
            {
                "phenotypes": labels,
                "local_changes": local_labels,
                "proxies": proxies,
                "bones": list(BONE_INDEX),
            }
        ),
    }
    path = Path(path)
    if max(n_vertices, len(skin_faces)) > np.iinfo(np.int16).max:
        raise SplatrigError("mesh too large for the asset's int16 indices")
    tensors = {k: v.contiguous() for k, v in tensors.items()}
    with atomic_path(path) as tmp:
        save_file(tensors, str(tmp), metadata=meta)
    if verbose:
        print(
            f"phenotype basis rank {rank}/{n_pheno} (worst vertex error {err * 1000:.3f} mm), "
            f"{len(local_labels)} local changes, {len(proxies)} proxies; "
            f"{path} {path.stat().st_size / 2**20:.1f} MiB"
        )
    return path


def _check_regressors(model, tensors: dict[str, torch.Tensor], order: np.ndarray) -> None:
    """The vertex-set regressors must give anny's own bone ends (on a non-default body)."""
    out = model(
        phenotype_kwargs={"age": 0.3, "weight": 0.9, "height": 0.2, "gender": 0.8},
        return_bone_ends=True,
    )
    verts = anny_to_canonical(out["rest_vertices"][0].double())
    inv = np.argsort(order)
    for end in ("head", "tail"):
        idx, w = tensors[f"{end}_index"], tensors[f"{end}_weight"].double()
        mine = (verts[idx] * w[..., None]).sum(1)
        theirs = anny_to_canonical(out[f"rest_bone_{end}s"][0].double())[inv]
        err = (mine - theirs).norm(dim=-1).max().item()
        if err > 1e-6:
            raise SplatrigError(f"bone {end} regressors disagree with anny by {err:.2e} m")


if __name__ == "__main__":
    build_default_asset()
