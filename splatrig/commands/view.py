"""``splatrig view``: look at a character, its rig and an animation in the browser."""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = "open a character (splats or mesh), its skeleton, weights and animation in the browser"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("input", metavar="INPUT", help="3DGS .ply splats, or a mesh (.obj/.glb/.ply)")
    p.add_argument("--rig", help="its rig; default: INPUT with .rig.safetensors, if present")
    p.add_argument("--motion", metavar="CLIP", help="BVH or glTF clip, or walk / dance / jump (needs a rig)")
    p.add_argument("--in-place", action="store_true", help="play the clip without horizontal root travel")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (0.0.0.0: every interface)")
    p.add_argument("--port", type=int, default=8080, help="port (the next free one if taken)")
    p.add_argument("--device", default="cpu", help="skinning device: cpu or cuda")
    p.add_argument(
        "--play-budget", type=int, default=100_000, help="most splats sent per frame while playing"
    )
    p.add_argument("--bone", help="start coloured by this bone's weights (e.g. LeftArm)")
    p.add_argument("--colour", choices=("own", "weight", "dominant"), help="start with this colouring")
    p.add_argument("--pose", choices=("input", "rest", "animated"), help="start in this pose")
    p.add_argument("--frame", type=int, default=0, help="start at this clip frame")
    p.add_argument(
        "--opacity", type=float, help="start with this opacity, 0.05..1 (see-through by default with a rig)"
    )
    p.add_argument("--out", default="frames", help="folder the 'export frames' button writes to")
    p.add_argument("--screenshot", metavar="PNG", help="save a headless-Chromium screenshot and exit")
    p.add_argument("--size", default="1280x720", help="screenshot size WxH")


def default_rig_path(input_path: Path) -> Path:
    """``char.ply`` -> ``char.rig.safetensors`` beside it (as ``splatrig animate`` looks for it)."""
    from .animate import RIG_SUFFIX

    return input_path.with_name(input_path.stem + RIG_SUFFIX)


def character_of(loaded, device: str):
    """The viewer's :class:`~splatrig.viewer.character.SplatCharacter` for splats, else a mesh
    character (grey, or the file's own vertex colours)."""
    import numpy as np

    from splatrig.gaussians import Gaussians
    from splatrig.viewer.character import MeshCharacter, SplatCharacter

    if isinstance(loaded, Gaussians):
        return SplatCharacter(loaded, device=device)
    visual = getattr(loaded.source, "visual", None)
    colors = None
    if getattr(visual, "kind", None) == "vertex" and len(visual.vertex_colors) == len(loaded.vertices):
        colors = np.asarray(visual.vertex_colors[:, :3], dtype=np.float32) / 255
    return MeshCharacter(loaded.vertices, loaded.faces, colors, device=device)


def load_motion(spec: str):
    """A BVH file, a glTF/GLB/VRM with animations (its first), or a bundled clip name (``walk``)."""
    from splatrig.bvh import bundled_motion, load_bvh

    path = Path(spec)
    if path.suffix.lower() in (".glb", ".gltf", ".vrm"):
        from splatrig.gltf_motion import load_gltf_motion

        return load_gltf_motion(path)
    return load_bvh(path if path.exists() or path.suffix else bundled_motion(spec))


def exporter(loaded, rig, clip, device: str):
    """The "export frames" action: ``out -> message``, writing what ``splatrig animate --out OUT``
    writes (PLY frames and ``bones.npz``; a partial folder of the same animation resumes)."""
    from splatrig.animate import animate, animate_mesh
    from splatrig.gaussians import Gaussians

    def export(out: Path) -> str:
        write = animate if isinstance(loaded, Gaussians) else animate_mesh
        paths = write(loaded, rig, clip, out, device=device, progress=False)
        return f"Wrote {len(paths)} frames to `{out}`"

    return export


def run(args: argparse.Namespace) -> int:
    from splatrig.errors import SplatrigError
    from splatrig.mesh import load_input
    from splatrig.rigfile import load_rig
    from splatrig.skeleton import BONE_INDEX

    try:
        import viser  # noqa: F401
    except ImportError:
        raise SplatrigError('the viewer needs viser: pip install "splatrig[viewer]" (or viser)') from None
    input_path = Path(args.input)
    loaded = load_input(input_path)
    character = character_of(loaded, args.device)
    rig_path = Path(args.rig) if args.rig else default_rig_path(input_path)
    rig = load_rig(rig_path) if args.rig or rig_path.exists() else None
    if rig is None:
        print(
            f"splatrig view: no rig ({rig_path} not found; `splatrig rig` makes one): showing the input alone"
        )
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
        from splatrig.animate import frame_transforms
        from splatrig.retarget import retarget

        clip = retarget(load_motion(args.motion), rig.rest_heads, in_place=args.in_place)
        frames, fps = frame_transforms(rig, clip).astype("float32"), clip.fps
        export = exporter(loaded, rig, clip, args.device)

    from splatrig.viewer.app import DOMINANT, OWN, WEIGHT, Viewer
    from splatrig.viewer.poses import ANIMATED, INPUT, REST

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
    if args.colour is not None:
        viewer.gui_coloring.value = {"own": OWN, "weight": WEIGHT, "dominant": DOMINANT}[args.colour]
    if args.pose is not None:
        viewer.set_pose({"input": INPUT, "rest": REST, "animated": ANIMATED}[args.pose])
    if frames is not None:
        viewer.gui_frame.value = min(max(args.frame, 0), len(frames) - 1)
    if args.opacity is not None:
        viewer.gui_opacity.value = min(max(args.opacity, 0.05), 1.0)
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
    if w < 800 or h < 500:
        raise SplatrigError(f"--size {args.size} is too small for the control panel; use at least 800x500")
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
