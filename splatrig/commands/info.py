"""``splatrig info FILE``: what a splat PLY, mesh or rig file holds."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

HELP = "describe a 3DGS PLY, a mesh (OBJ/GLB/glTF/VRM/PLY) or a .rig.safetensors file"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="FILE", help="splat PLY, mesh or rig file")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")


def _stats(values: np.ndarray) -> dict[str, float]:
    """min / median / mean / max of a float array, as plain floats."""
    v = np.asarray(values, dtype=np.float64).ravel()
    return {
        "min": float(v.min()),
        "median": float(np.median(v)),
        "mean": float(v.mean()),
        "max": float(v.max()),
    }


def _box(points: np.ndarray) -> dict[str, list[float]]:
    lo, hi = points.min(axis=0).astype(float), points.max(axis=0).astype(float)
    return {"bounds_min": lo.tolist(), "bounds_max": hi.tolist(), "extent": (hi - lo).tolist()}


def describe_splats(g) -> dict[str, object]:
    """Summary of a :class:`~splatrig.gaussians.Gaussians` (as loaded by ``load_ply``)."""
    layout = g._ply
    names = [p.name for p in layout.properties] if layout is not None else []
    norms = np.linalg.norm(g.rotations, axis=1)
    opacity = g.opacities()
    return {
        "kind": "3DGS splats",
        "splats": len(g),
        "sh_degree": g.sh_degree,
        **_box(g.means),
        "properties": names,
        "extra_properties": sorted(g.extra),
        "flat_2d_splats": layout is not None and "scale_2" not in names,
        "opacity": _stats(opacity),
        "nearly_transparent_fraction": float(np.mean(opacity < 0.05)),
        "scale": _stats(g.scales()),
        "rotation_norm": _stats(norms),
    }


def describe_mesh(m) -> dict[str, object]:
    """Summary of a :class:`~splatrig.mesh.Mesh`."""
    return {
        "kind": "mesh",
        "vertices": len(m.vertices),
        "faces": len(m.faces),
        **_box(m.vertices),
        "uv": m.uv is not None,
    }


def describe_rig(rig) -> dict[str, object]:
    """Summary of a :class:`~splatrig.rigfile.Rig`."""
    return {
        "kind": "rig",
        "bones": len(rig.heads),
        "points": rig.num_points,
        "influences_per_point": int(rig.weight_indices.shape[1]),
        "units": rig.units,
        "up_axis": rig.up_axis,
        "source": rig.source,
        **{f"heads_{k}": v for k, v in _box(rig.heads).items()},
        **{f"rest_heads_{k}": v for k, v in _box(rig.rest_heads).items()},
    }


def describe(path: str | Path) -> dict[str, object]:
    """Load ``path`` (rig, splats or mesh) and summarise it; errors are SplatrigError."""
    from ..mesh import Mesh, load_input
    from ..rigfile import load_rig

    path = Path(path)
    if path.name.endswith(".safetensors"):
        summary = describe_rig(load_rig(path))
    else:
        loaded = load_input(path)
        summary = describe_mesh(loaded) if isinstance(loaded, Mesh) else describe_splats(loaded)
        if not isinstance(loaded, Mesh) and loaded._ply is None:  # only decoded compressed PLYs
            summary["kind"] = "3DGS splats (SuperSplat compressed PLY, decoded)"
    return {"file": str(path), **summary}


def _format(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, dict):
        return "  ".join(f"{k} {_format(v)}" for k, v in value.items())
    if isinstance(value, list) and value and isinstance(value[0], float):
        return "(" + ", ".join(_format(v) for v in value) + ")"
    if isinstance(value, list):
        return f"{len(value)}: " + " ".join(_ranges(value)) if value else "-"
    return str(value)


def _ranges(names: list[str]) -> list[str]:
    """``f_rest_0 … f_rest_44`` -> ``f_rest_0..44`` (runs of consecutive numbered names)."""
    out: list[str] = []
    for name in names:
        stem, _, num = name.rpartition("_")
        if out and num.isdigit() and out[-1].startswith(f"{stem}_"):
            first, _, last = out[-1][len(stem) + 1 :].partition("..")
            if (last or first).isdigit() and int(last or first) + 1 == int(num):
                out[-1] = f"{stem}_{first}..{num}"
                continue
        out.append(name)
    return out


def run(args: argparse.Namespace) -> int:
    summary = describe(args.file)
    if args.json:
        print(json.dumps(summary))
        return 0
    width = max(map(len, summary))
    for key, value in summary.items():
        print(f"{key.replace('_', ' '):<{width}}  {_format(value)}")
    return 0
