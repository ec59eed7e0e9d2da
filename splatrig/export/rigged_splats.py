"""The rigged-splats package: splats once, skin weights once, bone transforms per frame.

What a GPU viewer needs to animate a character itself (Spark's ``SplatSkinning``,
a three.js/WebGPU shader, a game engine): a few MB instead of a PLY per frame.

A package is a directory ``NAME.rsplat/`` holding

``manifest.json``
    ``format`` ``"splatrig-rigged-splats"``, ``version``, file names, ``num_splats``,
    ``num_frames``, ``fps``, ``bone_names`` (``mixamorig:…``, 52), ``parents``,
    ``bind_pose`` (``"input"``), ``output_frame`` (``"canonical"`` or ``"input"``),
    ``sh_degree``, and the byte size of each file.
``splats.ply`` or ``splats.compressed.ply``
    The bind-pose splats: the **input splats exactly as captured** (the plain PLY is a
    byte copy of the input), or the SuperSplat compressed PLY of them
    (:mod:`splatrig.export.compressed_ply`, Morton-ordered; the skin follows the same
    order).
``skin.safetensors``
    ``bone_indices`` (N, 4) uint8 and ``bone_weights`` (N, 4) float16: each splat's
    four strongest bones, weights descending and summing to 1 (to float16 rounding;
    renormalise on load). Unused slots: index 0, weight 0.
``motion.safetensors``
    ``transforms`` (F, 52, 4, 4) float32, row-major, column vectors: bone ``b`` at frame
    ``f`` moves a bind-pose point to the frame, ``T_b(f) = S_b(f) · pose_to_rest_b``
    (exactly what ``splatrig animate`` applies, :func:`splatrig.animate.frame_transforms`);
    ``dual_quaternions`` (F, 52, 8) float32: the same rigid motions as unit dual
    quaternions ``[q_r | q_d]``, each part w, x, y, z, ``q_d = ½ t q_r``; ``scales``
    (F, 52) float32: the uniform scale factored out of ``T`` (1 unless the rig carries
    a scale; then the dual quaternions hold ``T``'s rotation and translation only);
    ``rest_transforms`` (52, 4, 4): bind pose → the canonical T-pose (``pose_to_rest``);
    ``heads`` (52, 3): bone heads in the bind pose (frame ``f``'s heads are
    ``T_b(f) · heads_b``). Metadata: ``fps``, ``bone_names``, ``parents`` (JSON).

Skinning a splat ``i`` at frame ``f`` (dual-quaternion skinning): blend the dual
quaternions of ``bone_indices[i]`` by ``bone_weights[i]`` (flip those whose real part
has a negative dot product with the strongest bone's), normalise by the real part's
length; ``μ' = R μ + t``, ``q' = q_r ⊗ q``, scales unchanged. For Spark's
``SplatSkinning``: ``setRestQuatPos(b, identity, 0)`` once, then per frame
``setBoneQuatPos(b, q_r, t)`` (three.js quaternions are x, y, z, w) and
``setSplatBones(i, bone_indices[i], bone_weights[i])``.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import quaternion as Q
from ..animate import frame_transforms
from ..errors import SplatrigError
from ..gaussians import Gaussians, load_ply
from ..ply import read_header
from ..retarget import Clip
from ..rigfile import Rig
from ..skeleton import BONE_NAMES, PARENTS, full_name
from .compressed_ply import decode, morton_order, read_compressed_ply, write_compressed_ply
from .influences import top_influences

FORMAT = "splatrig-rigged-splats"
VERSION = 1
MANIFEST = "manifest.json"
SKIN = "skin.safetensors"
MOTION = "motion.safetensors"
SPLATS_PLY = "splats.ply"
SPLATS_COMPRESSED = "splats.compressed.ply"


@contextmanager
def _atomic_dir(path: Path, protect: tuple[str | os.PathLike, ...]) -> Iterator[Path]:
    """Yield a temporary directory beside ``path``; swap it in on success. An existing
    ``path`` is replaced only if it is a rigged-splats package."""
    for p in protect:
        if Path(p).resolve() == path.resolve():
            raise SplatrigError("refusing to overwrite an input with an output", path)
    if path.exists() and not (path / MANIFEST).is_file():
        raise SplatrigError("exists and is not a rigged-splats package: refusing to replace it", path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        yield tmp
        old = None
        if path.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".old", dir=path.parent))
            os.replace(path, old / "package")
        os.replace(tmp, path)
        if old is not None:
            shutil.rmtree(old)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)


def _rigid_parts(transforms: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(F, 52, 4, 4) similarities -> (F, 52, 8) dual quaternions and (F, 52) scales."""
    scale = np.cbrt(np.linalg.det(transforms[..., :3, :3]))
    rigid = transforms.copy()
    rigid[..., :3, :3] /= scale[..., None, None]
    return Q.dual_from_matrix(rigid), scale


def write_rigged_splats(
    path: str | os.PathLike,
    splats: str | os.PathLike,
    rig: Rig,
    clip: Clip,
    *,
    compressed: bool = False,
    output_frame: str = "canonical",
) -> dict[str, int]:
    """Write the package ``path`` (a directory, written atomically) for the splat PLY
    ``splats`` rigged by ``rig`` and animated by ``clip`` (already retargeted and
    frame-selected). Returns the byte size of each file."""
    from safetensors.numpy import save_file

    path, splats = Path(path), Path(splats)
    header = read_header(splats)
    vertex = header.element("vertex")
    count = 0 if vertex is None else vertex.count
    if count != rig.num_points:
        raise SplatrigError(f"has {count} splats but the rig weights {rig.num_points} points", splats)
    transforms = frame_transforms(rig, clip, output_frame=output_frame)
    dq, scales = _rigid_parts(transforms)
    indices, weights = top_influences(rig)
    names = [full_name(n) for n in BONE_NAMES]
    with _atomic_dir(path, (splats,)) as tmp:
        if compressed:
            g = load_ply(splats)
            order = morton_order(g.means)
            write_compressed_ply(tmp / SPLATS_COMPRESSED, g, order)
            indices, weights, splat_file, sh_degree = (
                indices[order],
                weights[order],
                SPLATS_COMPRESSED,
                g.sh_degree,
            )
        else:
            shutil.copyfile(splats, tmp / SPLATS_PLY)
            splat_file = SPLATS_PLY
            n_rest = sum(p.name.startswith("f_rest_") for p in vertex.properties)
            sh_degree = {0: 0, 9: 1, 24: 2, 45: 3}.get(n_rest, 0)
        meta = {"bone_names": json.dumps(names), "parents": json.dumps(PARENTS.tolist())}
        save_file(
            {"bone_indices": indices, "bone_weights": weights.astype(np.float16)},
            str(tmp / SKIN),
            metadata={"format": FORMAT, **meta},
        )
        save_file(
            {
                "transforms": transforms.astype(np.float32),
                "dual_quaternions": dq.astype(np.float32),
                "scales": scales.astype(np.float32),
                "rest_transforms": rig.pose_to_rest.astype(np.float32),
                "heads": rig.heads.astype(np.float32),
            },
            str(tmp / MOTION),
            metadata={"format": FORMAT, "fps": repr(float(clip.fps)), **meta},
        )
        sizes = {name: (tmp / name).stat().st_size for name in (splat_file, SKIN, MOTION)}
        manifest = {
            "format": FORMAT,
            "version": VERSION,
            "splats": splat_file,
            "skin": SKIN,
            "motion": MOTION,
            "num_splats": int(count),
            "num_frames": int(transforms.shape[0]),
            "fps": float(clip.fps),
            "sh_degree": int(sh_degree),
            "bind_pose": "input",
            "output_frame": output_frame,
            "bone_names": names,
            "parents": PARENTS.tolist(),
            "source": str(splats.name),
            "motion_source": clip.source,
            "bytes": sizes,
        }
        (tmp / MANIFEST).write_text(json.dumps(manifest, indent=1))
        sizes[MANIFEST] = (tmp / MANIFEST).stat().st_size
    return sizes


@dataclass
class RiggedSplats:
    """A loaded package; arrays as described in the module docstring."""

    splats: Gaussians
    bone_indices: np.ndarray
    bone_weights: np.ndarray
    transforms: np.ndarray
    dual_quaternions: np.ndarray
    scales: np.ndarray
    rest_transforms: np.ndarray
    heads: np.ndarray
    manifest: dict


def load_rigged_splats(path: str | os.PathLike) -> RiggedSplats:
    """Read a package written by :func:`write_rigged_splats` (compressed splats are
    decoded); errors name the file at fault."""
    from safetensors import SafetensorError, safe_open

    path = Path(path)
    try:
        manifest = json.loads((path / MANIFEST).read_text())
    except FileNotFoundError:
        raise SplatrigError("not a rigged-splats package (no manifest.json)", path) from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise SplatrigError(f"broken manifest ({e})", path / MANIFEST) from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise SplatrigError("manifest is not a splatrig rigged-splats manifest", path / MANIFEST)

    def tensors(name: str) -> dict[str, np.ndarray]:
        try:
            with safe_open(str(path / name), framework="numpy") as f:
                return {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118 (safe_open is not a dict)
        except (FileNotFoundError, SafetensorError, OSError) as e:
            raise SplatrigError(f"not a readable safetensors file ({e})", path / name) from None

    skin, motion = tensors(manifest.get("skin", SKIN)), tensors(manifest.get("motion", MOTION))
    splat_path = path / manifest.get("splats", SPLATS_PLY)
    splats = (
        decode(read_compressed_ply(splat_path))
        if splat_path.name.endswith(".compressed.ply")
        else load_ply(splat_path)
    )
    try:
        out = RiggedSplats(
            splats,
            skin["bone_indices"],
            skin["bone_weights"].astype(np.float32),
            motion["transforms"],
            motion["dual_quaternions"],
            motion["scales"],
            motion["rest_transforms"],
            motion["heads"],
            manifest,
        )
    except KeyError as e:
        raise SplatrigError(f"package lacks the tensor {e}", path) from None
    if len(out.bone_indices) != len(splats) or out.transforms.shape[1:] != (52, 4, 4):
        raise SplatrigError(
            f"package arrays disagree: {len(splats)} splats, skin {out.bone_indices.shape}, "
            f"motion {out.transforms.shape}",
            path,
        )
    return out
