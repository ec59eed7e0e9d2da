"""``splatrig animate``: rigged splats + a BVH clip -> numbered PLY frames (+ bones.npz)."""

from __future__ import annotations

import argparse
import glob
import sys
from pathlib import Path

HELP = "animate rigged splats or meshes (a file, folder or glob) with a BVH clip into numbered frames"

RIG_SUFFIX = ".rig.safetensors"
#: Inputs picked from a folder: 3DGS (or mesh) PLYs and mesh files.
INPUT_SUFFIXES = (".ply", ".obj", ".glb", ".gltf", ".vrm")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("input", metavar="INPUT", help="3DGS PLY or mesh, a folder of them, or a quoted glob")
    p.add_argument(
        "--motion", required=True, metavar="CLIP", help="BVH clip, or a skinned glTF/GLB/VRM with animations"
    )
    p.add_argument("--animation", default="0", help="glTF animation name or index (default 0)")
    p.add_argument(
        "--out", required=True, metavar="DIR", help="output folder (one sub-folder per input in batch use)"
    )
    p.add_argument(
        "--rig",
        metavar="RIG",
        help=f"rig file, or a folder holding NAME{RIG_SUFFIX} per input; default: NAME{RIG_SUFFIX} "
        "beside the input, else rig it automatically (splatrig.rig) when available",
    )
    p.add_argument(
        "--up",
        metavar="AXIS",
        default="auto",
        help="when rigging automatically: the inputs' up direction (see splatrig rig; default auto)",
    )
    p.add_argument(
        "--forward",
        metavar="AXIS",
        default="auto",
        help="when rigging automatically: the direction the characters face (see splatrig rig; default auto)",
    )
    p.add_argument("--start", type=int, default=0, help="first output frame (after --fps resampling)")
    p.add_argument("--stop", type=int, default=None, help="end output frame (exclusive)")
    p.add_argument("--stride", type=int, default=1, help="keep every n-th frame")
    p.add_argument("--fps", type=float, default=None, help="resample the clip to this frame rate")
    p.add_argument("--compact", action="store_true", help="leave out higher SH coefficients (f_rest_*)")
    p.add_argument("--in-place", action="store_true", help="remove horizontal root travel")
    p.add_argument("--no-ground", action="store_true", help="do not shift the root to plant the feet")
    p.add_argument("--device", default="cpu", help="skinning device: cpu or cuda (default cpu)")
    p.add_argument("--method", choices=("dqs", "lbs"), default="dqs", help="skinning method (default dqs)")
    p.add_argument(
        "--frame", choices=("canonical", "input"), default="canonical", help="output coordinate frame"
    )
    p.add_argument(
        "--reference",
        default="auto",
        help="clip frame matching the T-pose: an index, 'rest' or 'auto' (default)",
    )
    p.add_argument(
        "--align", choices=("auto", "tpose", "bones"), default="auto", help="reference-pose alignment"
    )
    p.add_argument(
        "--keep-reference",
        action="store_true",
        help="keep a reference frame 0 the motion jumps away from (CMU's T-pose frame; dropped by default)",
    )
    p.add_argument(
        "--mesh-format", choices=("ply", "obj"), default="ply", help="frame file type for mesh inputs"
    )
    p.add_argument("--no-resume", action="store_true", help="rewrite frames already present")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def expand_inputs(spec: str) -> list[Path]:
    """A file, a folder (its splat/mesh files) or a glob -> sorted input paths."""
    from ..errors import SplatrigError

    path = Path(spec)
    if path.is_dir():
        found = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() in INPUT_SUFFIXES)
    elif path.exists():
        found = [path]
    else:
        found = sorted(Path(p) for p in glob.glob(spec) if Path(p).is_file())
    if not found:
        raise SplatrigError("no input files found", spec)
    return found


def find_rig(
    inp: Path,
    character,
    rig_arg: str | None,
    out_dir: Path,
    single: bool,
    device: str,
    up: str | None = "auto",
    forward: str | None = "auto",
):
    """The rig for ``inp``: the given file, ``NAME.rig.safetensors`` in a given folder or
    beside the input, else :func:`splatrig.rig` on the loaded ``character`` (``up`` and
    ``forward`` hints; saved to ``out_dir``)."""
    import splatrig

    from ..errors import SplatrigError
    from ..rigfile import Rig, load_rig, save_rig

    name = inp.stem + RIG_SUFFIX
    if rig_arg is not None:
        rig_path = Path(rig_arg)
        if rig_path.is_dir():
            return load_rig(rig_path / name)
        if not single:
            raise SplatrigError("one --rig file cannot serve several inputs; give a folder of rigs", rig_arg)
        return load_rig(rig_path)
    if (inp.parent / name).exists():
        return load_rig(inp.parent / name)
    try:
        auto = splatrig.rig  # lazy: imports the network
    except (ImportError, AttributeError):
        auto = None
    if not callable(auto):
        raise SplatrigError(
            "no rig given (--rig) or found beside the input, and automatic rigging is not available", inp
        )
    result = auto(character, device=device, rest=False, up=up, forward=forward)
    rig = result[0] if isinstance(result, tuple) else result
    if not isinstance(rig, Rig):
        raise SplatrigError(f"splatrig.rig returned {type(rig).__name__}, not a Rig", inp)
    save_rig(rig, out_dir / name)
    return rig


def run(args: argparse.Namespace) -> int:
    from ..animate import animate, animate_mesh
    from ..bvh import load_bvh
    from ..errors import SplatrigError
    from ..gltf_motion import GLTF_SUFFIXES, load_gltf_motion
    from ..mesh import Mesh, load_input
    from ..retarget import retarget

    inputs = expand_inputs(args.input)
    if Path(args.motion).suffix.lower() in GLTF_SUFFIXES:
        motion = load_gltf_motion(args.motion, args.animation, fps=args.fps or 30.0)
    else:
        motion = load_bvh(args.motion)
    reference = int(args.reference) if args.reference.lstrip("-").isdigit() else args.reference
    single = len(inputs) == 1
    out_root = Path(args.out)
    done: list[tuple[Path, int]] = []
    failed: list[tuple[Path, str]] = []
    for inp in inputs:
        out_dir = out_root if single else out_root / inp.stem
        try:
            character = load_input(inp)
            rig = find_rig(inp, character, args.rig, out_dir, single, args.device, args.up, args.forward)
            clip = retarget(
                motion,
                rig.rest_heads,
                reference=reference,
                align=args.align,
                in_place=args.in_place,
                keep_reference=True if args.keep_reference else None,
                ground=not args.no_ground,
            )
            options = dict(
                start=args.start,
                stop=args.stop,
                stride=args.stride,
                fps=args.fps,
                method=args.method,
                device=args.device,
                output_frame=args.frame,
                resume=not args.no_resume,
                progress=not args.quiet,
            )
            if isinstance(character, Mesh):
                frames = animate_mesh(character, rig, clip, out_dir, file_type=args.mesh_format, **options)
            else:
                frames = animate(character, rig, clip, out_dir, compact=args.compact, **options)
        except SplatrigError as e:
            if single:
                raise
            failed.append((inp, str(e)))
            print(f"splatrig animate: {inp}: failed: {e}", file=sys.stderr)
            continue
        except Exception as e:  # keep a batch going past unexpected failures too, but report them
            if single:
                raise
            failed.append((inp, f"{type(e).__name__}: {e}"))
            print(f"splatrig animate: {inp}: failed: {type(e).__name__}: {e}", file=sys.stderr)
            continue
        done.append((out_dir, len(frames)))
    for out_dir, n in done:
        print(f"{out_dir}: {n} frames")
    if not single:
        print(f"animated {len(done)} of {len(inputs)} inputs, {len(failed)} failed")
        for inp, why in failed:
            print(f"  FAILED {inp}: {why}")
    return 1 if failed else 0
