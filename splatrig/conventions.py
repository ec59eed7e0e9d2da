"""The conventions of splatrig, stated once.

* **Quaternions** are stored ``(w, x, y, z)`` everywhere in splatrig, as the 3DGS PLY
  stores ``rot_0..3``. Warp's ``wp.quat`` is ``(x, y, z, w)``: the only conversion
  happens at the kernel boundary (:func:`wxyz_to_xyzw`, :func:`xyzw_to_wxyz`).
* **Canonical frame** (the rest pose of every rig): right-handed, **+Y up**, the
  character faces **+Z**, its left hand points to **+X** (the glTF convention).
  Inputs come in any frame; a rig stores the similarity ``canonical_from_input``.
  Where the user knows an input's up direction, it is named as an axis (``"+y"``,
  ``"-z"``) or three numbers (:func:`axis_vector`); where a file format's
  specification fixes it (glTF 2.0 and VRM: +Y), ``"auto"`` takes it from there
  (:data:`FORMAT_UP`, :func:`up_hint`). Where the user also knows which way the character
  faces, it is named the same way (:func:`forward_hint`). A format's facing rule
  (:data:`FORMAT_FRONT`) is no hint, since files break it (of the seven validation
  characters, one glTF faces +X), but it breaks the one tie the frame search cannot: a
  facing found more than :data:`FRONT_TIE_DEG` degrees from the format's front is taken
  for the search's front/back confusion and turned to that front (:func:`front_prior`).
* **Units**: canonical space keeps the input's length unit (scale 1 unless the user
  asks otherwise); the rig records the unit name. Motion clips are rescaled by leg
  length, so no absolute unit is ever assumed.
* **Bone transforms** are 4x4 float matrices acting on column vectors
  (``p' = M[:3, :3] @ p + M[:3, 3]``), in the Mixamo-52 order of
  :mod:`splatrig.skeleton`.
* **Dual quaternions** are 8 floats: real part ``(w, x, y, z)`` then dual part
  ``(w, x, y, z)``.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np

UP = np.array([0.0, 1.0, 0.0])
FORWARD = np.array([0.0, 0.0, 1.0])
LEFT = np.array([1.0, 0.0, 0.0])

#: The up axis of file formats whose specification fixes it, by suffix. Others (OBJ,
#: PLY, 3DGS captures) have no such rule, so their orientation is searched.
FORMAT_UP = {".glb": "+y", ".gltf": "+y", ".vrm": "+y"}


#: The way a character faces where a format's specification says so, by format: glTF 2.0
#: ("the front of a glTF asset faces +Z"), VRM 1.0 (+Z, as glTF) and VRM 0.x (-Z).
FORMAT_FRONT = {"gltf": "+z", "vrm1": "+z", "vrm0": "-z"}

#: A forward hint must lie at least this far from the up hint (degrees).
MIN_FORWARD_TO_UP = 45.0

#: A searched facing this far or farther from the format's front (degrees) is the search's
#: front/back confusion (a character's skeleton fits it about as well facing either way),
#: not a character turned sideways, which the search tells apart: so it is turned round.
FRONT_TIE_DEG = 135.0


def axis_vector(spec: str | Sequence[float], name: str = "up") -> np.ndarray:
    """``"+y"``, ``"y"``, ``"-z"``, ``"0,0,1"`` or three numbers -> (3,) unit vector.

    Raises ValueError (with the accepted forms, calling it the ``name`` direction) for
    anything else.
    """
    if isinstance(spec, str):
        text = spec.strip().lower()
        if text.lstrip("+-") in ("x", "y", "z") and len(text) <= 2:
            return np.eye(3)["xyz".index(text[-1])] * (-1.0 if text.startswith("-") else 1.0)
        parts = text.replace(",", " ").split()
    else:
        parts = list(spec)
    try:
        v = np.array([float(p) for p in parts], dtype=np.float64)
    except (TypeError, ValueError):
        v = np.zeros(0)
    if v.shape != (3,) or not np.isfinite(v).all() or np.linalg.norm(v) == 0:
        raise ValueError(f"the {name} direction is +x/-x/+y/-y/+z/-z or three numbers, not {spec!r}")
    return v / np.linalg.norm(v)


def _word(spec: object) -> str | None:
    """A hint given as a word (``"auto"``, ``"any"``), normalised; None for anything else."""
    return spec.strip().lower() if isinstance(spec, str) else None


def _along(v: np.ndarray, up: np.ndarray) -> bool:
    """Whether the unit direction ``v`` lies within :data:`MIN_FORWARD_TO_UP` degrees of ``up``
    (either way), too near it to be a facing across it."""
    return abs(float(v @ up)) > np.cos(np.radians(MIN_FORWARD_TO_UP))


def up_hint(spec: str | Sequence[float] | None, path: str | os.PathLike | None = None) -> np.ndarray | None:
    """The up direction a rig may assume: (3,) unit vector, or None (search every orientation).

    ``spec``: ``"auto"`` (the format's own up, :data:`FORMAT_UP`, by ``path``'s suffix;
    None where the format has none), ``"any"`` or None (no hint), else an axis or three
    numbers (:func:`axis_vector`; ValueError for anything else).
    """
    word = _word(spec)
    if spec is None or word == "any":
        return None
    if word == "auto":
        own = FORMAT_UP.get(os.path.splitext(os.fspath(path))[1].lower()) if path else None
        return None if own is None else axis_vector(own)
    try:
        return axis_vector(spec)
    except ValueError as e:  # name the two words only this entry point takes
        raise ValueError(f"{e} (or auto, any)") from None


def forward_hint(spec: str | Sequence[float] | None, up: np.ndarray | None) -> np.ndarray | None:
    """The direction the character faces, where the user knows it: (3,) unit vector, or None.

    ``spec``: None, ``"auto"`` or ``"any"`` (unknown: the frame search decides; see
    :func:`front_prior` for what ``"auto"`` adds) or an axis / three numbers
    (:func:`axis_vector`). It completes an ``up`` hint into the whole frame, so ValueError
    without one (a facing alone leaves upside down open, and measured worse than no hint
    on posed characters), for a facing within :data:`MIN_FORWARD_TO_UP` degrees of the up,
    and for anything that is not a direction.
    """
    if spec is None or _word(spec) in ("auto", "any"):
        return None
    v = axis_vector(spec, "forward")
    if up is None:
        raise ValueError("a forward direction needs the up direction too (--up, or a glTF/GLB/VRM file)")
    if _along(v, up):
        raise ValueError(f"the forward direction {spec!r} lies along the up direction; give one across it")
    return v


def front_prior(
    spec: str | Sequence[float] | None, up: np.ndarray | None, front: np.ndarray | None
) -> np.ndarray | None:
    """The format's front as the frame search's front/back tie-break (:data:`FRONT_TIE_DEG`),
    where it applies: (3,) unit vector, or None.

    Only with ``spec`` ``"auto"`` (no forward hint, the format's rule wanted), an ``up`` in
    use and a ``front`` (the input's declared facing, e.g. :attr:`splatrig.mesh.Mesh.front`)
    across it: a front along the up (a glTF file given ``--up +z``) says nothing.
    """
    if _word(spec) != "auto" or up is None or front is None:
        return None
    f = np.asarray(front, dtype=np.float64)
    if _along(f, up):
        return None
    f = f - (f @ up) * up  # the facing is searched across the up only
    return f / np.linalg.norm(f)


def _nearest_axis(v: np.ndarray) -> tuple[str, float]:
    """(3,) unit vector -> (``"+Y"``-style name of the nearest signed axis, |cosine| to it)."""
    k = int(np.argmax(np.abs(v)))
    return ("+" if v[k] > 0 else "-") + "XYZ"[k], float(abs(v[k]))


def axis_name(v: np.ndarray) -> str:
    """(3,) unit vector -> ``"+Y"``-style name for a coordinate axis, else ``"x,y,z"``
    (the form a rig file's ``up_axis`` records)."""
    name, cos = _nearest_axis(v)
    if abs(cos - 1.0) < 1e-9:
        return name
    return ",".join(f"{c:.4f}" for c in v)


def nearest_axis(v: np.ndarray) -> str:
    """(3,) direction -> the nearest signed coordinate axis, ``"+Z"``, with the angle to it
    where that is 5° or more (``"+Z~24°"``): how the rig command reports a frame."""
    name, cos = _nearest_axis(np.asarray(v, dtype=np.float64) / np.linalg.norm(v))
    angle = float(np.degrees(np.arccos(min(1.0, cos))))
    return name if angle < 5.0 else f"{name}~{angle:.0f}°"


def wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    """(..., 4) w,x,y,z -> x,y,z,w (Warp's order)."""
    return np.concatenate([q[..., 1:4], q[..., :1]], axis=-1)


def xyzw_to_wxyz(q: np.ndarray) -> np.ndarray:
    """(..., 4) x,y,z,w (Warp's order) -> w,x,y,z."""
    return np.concatenate([q[..., 3:4], q[..., :3]], axis=-1)
