"""``splatrig view``: look at a character, its rig and an animation in the browser."""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = "open a character (splats or mesh), its skeleton, weights and animation in the browser"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("input", metavar="INPUT", help="3DGS .ply splats, or a mesh (.obj/.glb/.ply)")
    p.add_argument("--rig", help="its rig; default: INPUT with .rig.safetensors, if present")
    p.add_argument("--motion", metavar="CLIP", help="a BVH clip to play (needs a rig)")
    p.add_argument("--in-place", action="store_true", help="play the clip without horizontal root travel")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (0.0.0.0: every interface)")
    p.add_argument("--port", type=int, default=8080, help="port (the next free one if taken)")
    p.add_argument("--device", default="cpu", help="skinning device: cpu or cuda")
    p.add_argument(
        "--play-budget", type=int, default=100_000, help="most splats sent per frame while playing"
    )
    p.add_argument("--bone", help="start coloured by this bone's weights (e.g. LeftArm)")
    p.add_argument("--out", default="frames", help="folder the 'export frames' button writes to")
    p.add_argument("--screenshot", metavar="PNG", help="save a headless-Chromium screenshot and exit")
    p.add_argument("--size", default="1280x720", help="screenshot size WxH")


def default_rig_path(input_path: Path) -> Path:
    """``char.ply`` -> ``char.rig.safetensors`` beside it."""
    return input_path.with_name(input_path.stem + ".rig.safetensors")


def load_character(path: Path, device: str):
    """A :class:`~splatrig.viewer.character.SplatCharacter` for 3DGS PLYs, else a mesh character
    (grey, or the file's own vertex colours)."""
    import numpy as np

    from splatrig.gaussians import Gaussians
    from splatrig.mesh import load_input
    from splatrig.viewer.character import MeshCharacter, SplatCharacter

    loaded = load_input(path)
    if isinstance(loaded, Gaussians):
        return SplatCharacter(loaded, device=device)
    visual = getattr(loaded.source, "visual", None)
    colors = None
    if getattr(visual, "kind", None) == "vertex" and len(visual.vertex_colors) == len(loaded.vertices):
        colors = np.asarray(visual.vertex_colors[:, :3], dtype=np.float32) / 255
    return MeshCharacter(loaded.vertices, loaded.faces, colors, device=device)


def run(args: argparse.Namespace) -> int:
    from splatrig.errors import SplatrigError
    from splatrig.rigfile import load_rig
    from splatrig.skeleton import BONE_INDEX

    input_path = Path(args.input)
    character = load_character(input_path, args.device)
    rig_path = Path(args.rig) if args.rig else default_rig_path(input_path)
    rig = load_rig(rig_path) if args.rig or rig_path.exists() else None
    if rig is None:
        print(f"splatrig view: no rig ({rig_path} not found): showing the character alone")
    elif rig.num_points != len(character):
        raise SplatrigError(
            f"the rig has weights for {rig.num_points} points but {input_path} has {len(character)}", rig_path
        )
    if args.bone is not None and args.bone not in BONE_INDEX:
        raise SplatrigError(f"--bone {args.bone!r} is not a Mixamo-52 bone name (e.g. LeftArm, Head)")

    frames, fps, export = None, 30.0, None
    if args.motion:
        if rig is None:
            raise SplatrigError("--motion needs a rig (--rig RIG)", input_path)
        from splatrig.animate import animate, frame_transforms
        from splatrig.bvh import load_bvh
        from splatrig.retarget import retarget

        clip = retarget(load_bvh(args.motion), rig.rest_heads, in_place=args.in_place)
        frames, fps = frame_transforms(rig, clip).astype("float32"), clip.fps
        if character.kind == "splats":

            def export(out: Path) -> str:
                paths = animate(character.gaussians, rig, clip, out, device=args.device, progress=False)
                return f"Wrote {len(paths)} frames to `{out}`"

    from splatrig.viewer.app import Viewer

    viewer = Viewer(
        character,
        rig,
        frames,
        fps,
        export,
        host=args.host,
        port=args.port,
        play_budget=args.play_budget,
        default_out=args.out,
    )
    if args.bone is not None:
        viewer.select_bone(args.bone)
    if args.screenshot:
        return _screenshot(viewer, args)
    print(f"splatrig view: open {viewer.url} in a browser (Ctrl-C to stop)", flush=True)
    viewer.serve_forever()
    return 0


def _screenshot(viewer, args: argparse.Namespace) -> int:
    """Open the viewer in headless Chromium, wait until the character is drawn, save a PNG."""
    from splatrig.errors import SplatrigError
    from splatrig.viewer.browser import Browser, canvas_pixels, dismiss_notifications, drawn, save_png

    try:
        w, h = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        raise SplatrigError(f"--size must look like 1280x720, got {args.size!r}") from None
    try:
        viewer.wait_drawn(60)
        with Browser((w, h)) as browser:
            browser.open(viewer.url)
            png = browser.capture_when(lambda p: drawn(canvas_pixels(p)).mean() > 0.002, timeout_s=90)
            if drawn(canvas_pixels(png)).mean() <= 0.002:
                raise SplatrigError("the page did not draw the character within 90 s", args.screenshot)
            dismiss_notifications(browser)
            png = browser.capture_settled(settle_s=1.5)
    finally:
        viewer.close()
    print(f"splatrig view: wrote {save_png(png, args.screenshot)}")
    return 0
