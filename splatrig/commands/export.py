"""``splatrig export``: a rigged character as a GLB, compressed PLY, .splat or rigged-splats package."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

HELP = "export rigged characters: mesh as GLB; splats as compressed PLY, .splat or a rigged-splats package"

FORMATS = ("glb", "compressed-ply", "splat", "rigged-splats")
FRAME_SUFFIX = {"compressed-ply": ".compressed.ply", "splat": ".splat"}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "input", metavar="INPUT", help="mesh (OBJ/GLB/PLY...) for glb, 3DGS PLY for the other formats"
    )
    p.add_argument("--rig", required=True, metavar="RIG", help="rig file (*.rig.safetensors) of INPUT")
    p.add_argument("--format", required=True, choices=FORMATS, help="output format")
    p.add_argument(
        "--out",
        required=True,
        metavar="OUT",
        help="output file (glb; compressed-ply/splat without --motion), folder of frames "
        "(compressed-ply/splat with --motion) or package folder NAME.rsplat (rigged-splats)",
    )
    p.add_argument("--motion", metavar="CLIP.bvh", help="BVH clip (required for rigged-splats)")
    p.add_argument("--start", type=int, default=0, help="first frame (after --fps resampling)")
    p.add_argument("--stop", type=int, default=None, help="end frame (exclusive)")
    p.add_argument("--stride", type=int, default=1, help="keep every n-th frame")
    p.add_argument("--fps", type=float, default=None, help="resample the clip to this frame rate")
    p.add_argument("--in-place", action="store_true", help="remove horizontal root travel")
    p.add_argument(
        "--reference", default="auto", help="clip frame matching the T-pose: index, 'rest', 'auto'"
    )
    p.add_argument("--align", choices=("auto", "tpose", "bones"), default="auto", help="reference alignment")
    p.add_argument(
        "--frame",
        choices=("canonical", "input"),
        default="canonical",
        help="coordinate frame of posed output",
    )
    p.add_argument(
        "--compressed", action="store_true", help="rigged-splats: store the splats as compressed PLY"
    )
    p.add_argument("--device", default="cpu", help="skinning device for frame output: cpu or cuda")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _size(path: Path) -> int:
    return (
        sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
        if path.is_dir()
        else path.stat().st_size
    )


def _clip(args: argparse.Namespace, rig):
    from ..animate import select_frames
    from ..bvh import load_bvh
    from ..retarget import retarget

    reference = int(args.reference) if args.reference.lstrip("-").isdigit() else args.reference
    clip = retarget(
        load_bvh(args.motion), rig.rest_heads, reference=reference, align=args.align, in_place=args.in_place
    )
    return select_frames(clip, start=args.start, stop=args.stop, stride=args.stride, fps=args.fps)


def _splat_frames(args: argparse.Namespace, rig, clip, out: Path) -> int:
    """Skin every frame and write it in the chosen splat format; returns the frame count."""
    import numpy as np

    from ..animate import frame_transforms, write_frames
    from ..errors import SplatrigError
    from ..export.compressed_ply import morton_order, write_compressed_ply
    from ..export.splat_format import write_splat
    from ..gaussians import load_ply
    from ..skinning import as_weights, skin

    g = load_ply(args.input)
    if len(g) != rig.num_points:
        raise SplatrigError(f"has {len(g)} splats but the rig weights {rig.num_points} points", args.input)
    weights = as_weights((rig.weight_indices, rig.weight_values))
    transforms = frame_transforms(rig, clip, output_frame=args.frame).astype(np.float32)
    order = morton_order(g.means)  # one order for all frames: splat i is the same splat in every file

    def write(i: int, path: Path) -> None:
        posed = skin(g, weights, transforms[i], device=args.device, rotate_sh=args.format != "splat")
        if args.format == "splat":
            write_splat(path, posed)
        else:
            write_compressed_ply(path, posed, order)

    paths = write_frames(
        out,
        transforms,
        clip.fps,
        write,
        suffix=FRAME_SUFFIX[args.format],
        output_frame=args.frame,
        settings={"format": args.format, "method": "dqs"},
        source=clip.source,
        resume=False,
        progress=not args.quiet,
    )
    return len(paths)


def run(args: argparse.Namespace) -> int:
    from ..errors import SplatrigError
    from ..rigfile import load_rig

    started = time.perf_counter()
    inp, out = Path(args.input), Path(args.out)
    if not inp.is_file():
        raise SplatrigError("no such input file", inp)
    rig = load_rig(args.rig)
    clip = _clip(args, rig) if args.motion else None
    detail = ""
    if args.format == "glb":
        from ..export.glb import write_rigged_glb
        from ..mesh import is_splat_ply, load_mesh

        if is_splat_ply(inp):
            raise SplatrigError("GLB export needs a mesh; for splats use --format rigged-splats", inp)
        write_rigged_glb(out, rig, load_mesh(inp), clip, name=inp.stem, protect=(inp,))
        detail = f"{rig.num_points} vertices, 52 joints" + (f", {clip.num_frames} frames" if clip else "")
    elif args.format == "rigged-splats":
        from ..export.rigged_splats import write_rigged_splats

        if clip is None:
            raise SplatrigError("rigged-splats needs --motion")
        sizes = write_rigged_splats(out, inp, rig, clip, compressed=args.compressed, output_frame=args.frame)
        detail = ", ".join(f"{name} {size / 1e6:.2f} MB" for name, size in sizes.items())
    elif clip is not None:
        detail = f"{_splat_frames(args, rig, clip, out)} frames"
    else:
        from ..export.compressed_ply import write_compressed_ply
        from ..export.splat_format import write_splat
        from ..gaussians import load_ply

        g = load_ply(inp)
        if len(g) != rig.num_points:
            raise SplatrigError(f"has {len(g)} splats but the rig weights {rig.num_points} points", inp)
        (write_splat if args.format == "splat" else write_compressed_ply)(out, g, protect=(inp,))
        detail = f"{len(g)} splats"
    seconds = time.perf_counter() - started
    print(f"{out}: {args.format}, {_size(out) / 1e6:.2f} MB ({detail}) in {seconds:.2f} s")
    return 0
