"""``splatrig rig``: predict the skeleton, blend weights and pose-to-rest of characters."""

from __future__ import annotations

import argparse
import glob
import time
from pathlib import Path

HELP = "rig humanoid splats (.ply) or meshes (.obj/.glb/.gltf/.vrm/.ply): writes INPUT.rig.safetensors"
INPUT_SUFFIXES = (".ply", ".obj", ".glb", ".gltf", ".vrm")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="files, folders or glob patterns")
    p.add_argument(
        "-o", "--output", help="rig file (one input) or folder (several); default: beside each input"
    )
    p.add_argument("--rest-out", help="also write the input in the T-pose rest: a file (one input) or folder")
    p.add_argument("--device", default="cpu", help="cpu or cuda")
    p.add_argument("--weights", help="network weights (default: the shipped ones)")
    p.add_argument("--seed", type=int, default=0, help="point-sampling seed (rigs are reproducible)")
    p.add_argument(
        "--up",
        metavar="AXIS",
        default="auto",
        help="the inputs' up direction where known (+z for Z-up captures, --up=-y, or x,y,z): only "
        "the facing is then searched; 'auto' (default): +y for glTF/GLB/VRM, whose specification "
        "fixes it, any orientation for other formats; 'any': search every orientation",
    )
    p.add_argument(
        "--forward",
        metavar="AXIS",
        default="auto",
        help="the direction the characters face where known (+z, --forward=-x, or x,y,z; needs "
        "an up: --up, or a glTF/GLB/VRM file): the frame is then the hinted one; give it when a "
        "rig comes out facing backwards; 'auto' (default): searched, but a glTF/GLB/VRM "
        "character found facing away from its format's front (glTF +Z, VRM 0.x -Z) is turned "
        "to it; 'any': searched",
    )
    p.add_argument(
        "--no-humanoid-check", action="store_true", help="rig even inputs that do not look humanoid"
    )
    p.add_argument(
        "--blend-pieces",
        action="store_true",
        help="keep the network's blended weights on a mesh's separate pieces that are nearly one "
        "bone (default: bind such pieces rigidly, as robots and mannequins are modelled)",
    )


def expand(inputs: list[str]) -> list[Path]:
    """Files named, files in named folders (rig inputs only), glob matches; in order, once each."""
    out: list[Path] = []
    for item in inputs:
        p = Path(item)
        if p.is_dir():
            found = sorted(q for q in p.iterdir() if q.suffix.lower() in INPUT_SUFFIXES and q.is_file())
        elif any(c in item for c in "*?["):
            found = sorted(Path(q) for q in glob.glob(item) if Path(q).is_file())
        else:
            found = [p]
        out += [q for q in found if q not in out]
    return out


def _target(option: str | None, source: Path, batch: bool, suffix: str) -> Path:
    if option is None:
        return source.with_name(source.stem + suffix)
    return Path(option) / (source.stem + suffix) if batch else Path(option)


def save_rest(rest, path: Path, source: Path) -> None:
    """Write the rest-pose splats (3DGS PLY) or mesh (format from the suffix) atomically."""
    from splatrig.atomic import atomic_path
    from splatrig.errors import SplatrigError
    from splatrig.gaussians import Gaussians, save_ply

    if isinstance(rest, Gaussians):
        save_ply(rest, path)
        return
    import trimesh

    mesh = trimesh.Trimesh(rest.vertices, rest.faces, vertex_normals=rest.normals, process=False)
    with atomic_path(path, protect=(source,)) as tmp:
        try:
            mesh.export(tmp, file_type=path.suffix.lstrip(".").lower() or "ply")
        except (ValueError, KeyError) as e:
            raise SplatrigError(f"cannot write a mesh in this format ({e})", path) from None


def run(args: argparse.Namespace) -> int:
    import splatrig
    from splatrig.conventions import FORWARD, UP, nearest_axis
    from splatrig.errors import SplatrigError
    from splatrig.rigfile import save_rig

    sources = expand(args.inputs)
    if not sources:
        raise SplatrigError(f"no input files match {' '.join(args.inputs)}")
    batch = len(sources) > 1
    failed = []
    for src in sources:
        t0 = time.perf_counter()
        try:
            rig_path = _target(args.output, src, batch, ".rig.safetensors")
            rest_path = (
                None if args.rest_out is None else _target(args.rest_out, src, batch, "_rest" + src.suffix)
            )
            if src.resolve() in {rig_path.resolve(), rest_path and rest_path.resolve()}:
                raise SplatrigError("refusing to overwrite the input with an output", src)
            rig, rest = splatrig.rig(
                src,
                device=args.device,
                weights=args.weights,
                seed=args.seed,
                rest=rest_path is not None,
                check_humanoid=not args.no_humanoid_check,
                up=args.up,
                forward=args.forward,
                rigid_mesh_pieces=not args.blend_pieces,
            )
            save_rig(rig, rig_path)
            if rest_path is not None:
                save_rest(rest, rest_path, src)
            extra = f", rest pose -> {rest_path}" if rest_path else ""
            took = time.perf_counter() - t0
            # The frame it found, so that a rig facing backwards is seen (and fixed: --forward).
            up, facing = (nearest_axis(rig.input_direction(d)) for d in (UP, FORWARD))
            frame = f"up {up}, facing {facing}"
            print(f"{src}: {rig.num_points} points rigged in {took:.2f} s ({frame}) -> {rig_path}{extra}")
        except SplatrigError as e:
            failed.append(src)
            print(f"{src}: FAILED: {e.problem if e.path else e}")
        except (OSError, RuntimeError, MemoryError) as e:  # keep going through a batch
            failed.append(src)
            print(f"{src}: FAILED: {type(e).__name__}: {e}")
    if batch or failed:
        print(f"rigged {len(sources) - len(failed)} of {len(sources)}; failed: {len(failed)}")
    return 1 if failed else 0
