"""Animate a rigged character with a retargeted clip: bone transforms, skinned PLY frames.

Per frame f and bone b the transform applied to the character's points is

    ``T_b(f) = S_b(f) · pose_to_rest_b``

with ``pose_to_rest_b`` (from the rig) taking the captured input pose to the canonical
T-pose rest, and ``S_b(f)`` (:func:`splatrig.skeleton.skinning_transforms` of the clip's
forward kinematics on ``rig.rest_heads``) taking the rest to the frame pose. Output is
in the canonical frame (+Y up, facing +Z), or back in the input's frame with
``output_frame="input"`` (``T_b(f)`` is then preceded by ``canonical_from_input⁻¹``).

:func:`animate` writes ``frame_00000.ply`` … (numbered from 0 in output order) and
``bones.npz`` (the transforms, bone names and fps, so a viewer can skin on the fly
from the rest splats and the rig's weights). Every file is written under a temporary
name and renamed, so an interrupted run leaves only complete frames; a re-run with
``resume=True`` checks that ``bones.npz`` describes the same animation (transforms and
settings) and skips the frames already present.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TextIO

import numpy as np

from .atomic import atomic_path
from .errors import SplatrigError
from .gaussians import Gaussians, save_ply
from .mesh import Mesh
from .retarget import Clip
from .rigfile import Rig
from .skeleton import BONE_NAMES, PARENTS, skinning_transforms

OUTPUT_FRAMES = ("canonical", "input")
BONES_FILE = "bones.npz"
FRAME_PATTERN = "frame_{:05d}"


def frame_transforms(rig: Rig, clip: Clip, *, output_frame: str = "canonical") -> np.ndarray:
    """(F, 52, 4, 4) float64 transforms taking the rig's input-pose points to each frame."""
    if output_frame not in OUTPUT_FRAMES:
        raise SplatrigError(f"output_frame must be one of {OUTPUT_FRAMES}, got {output_frame!r}")
    rest_heads = rig.rest_heads.astype(np.float64)
    posed = skinning_transforms(rest_heads, clip.world(rest_heads))
    out = posed @ rig.pose_to_rest.astype(np.float64)
    if output_frame == "input":
        out = np.linalg.inv(rig.canonical_from_input.astype(np.float64)) @ out
    return out


def select_frames(
    clip: Clip, *, start: int = 0, stop: int | None = None, stride: int = 1, fps: float | None = None
):
    """The clip resampled to ``fps`` (if given), then frames ``start:stop:stride``."""
    if fps is not None:
        clip = clip.resample(fps)
    return clip.select(start, stop, stride)


class Progress:
    """A one-line progress bar on ``stream`` (stderr), redrawn at most 10 times a second."""

    def __init__(
        self, total: int, label: str = "", *, done: int = 0, stream: TextIO | None = None, width: int = 30
    ) -> None:
        """``done`` items are complete already (resumed) and do not count toward the rate."""
        self.total, self.label, self.width = max(total, 1), label, width
        self.stream = sys.stderr if stream is None else stream
        self.start = time.monotonic()
        self.last = 0.0
        self.done = self.initial = done
        self.shown = -1

    def update(self, done: int) -> None:
        self.done = done
        now = time.monotonic()
        if done < self.total and now - self.last < 0.1:
            return
        self.last, self.shown = now, done
        filled = int(self.width * done / self.total)
        rate = (done - self.initial) / max(now - self.start, 1e-9)
        eta = (self.total - done) / rate if rate > 0 else float("inf")
        self.stream.write(
            f"\r{self.label}[{'#' * filled}{'.' * (self.width - filled)}] {done}/{self.total} "
            f"{rate:.1f}/s ETA {eta:.0f}s "
        )
        self.stream.flush()

    def close(self) -> None:
        if self.shown != self.done:
            self.last = 0.0
            self.update(self.done)
        self.stream.write("\n")
        self.stream.flush()


def _skin(
    g: Gaussians, weights: object, transforms: np.ndarray, *, method: str, device: str, rotate_sh: bool
) -> Gaussians:
    """Skin ``g`` with one (52, 4, 4) table through :func:`splatrig.skinning.skin`."""
    from .skinning import skin

    return skin(g, weights, transforms.astype(np.float32), method=method, device=device, rotate_sh=rotate_sh)


def _same_animation(path: Path, transforms: np.ndarray, settings: str) -> None:
    """Refuse to resume into a folder animated with other transforms or settings."""
    try:
        with np.load(path) as old:
            same = (
                str(old["settings"]) == settings
                and old["transforms"].shape == transforms.shape
                and np.allclose(old["transforms"], transforms.astype(np.float32), atol=1e-5)
            )
    except (OSError, KeyError, ValueError) as e:
        raise SplatrigError(f"unreadable bone transforms from an earlier run ({e})", path) from None
    if not same:
        raise SplatrigError(
            "this folder holds frames of a different animation (rig, clip or options changed); "
            "use another output folder or resume=False",
            path,
        )


def save_bones(
    path: Path, transforms: np.ndarray, fps: float, output_frame: str, source: str, settings: str
) -> None:
    """Write ``bones.npz``: ``transforms`` (F, 52, 4, 4) f32, ``bone_names``, ``parents``,
    ``fps``, ``output_frame``, the clip ``source`` and the frame ``settings`` (JSON)."""
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez(
            f,
            transforms=transforms.astype(np.float32),
            bone_names=np.array(BONE_NAMES),
            parents=PARENTS,
            fps=np.float64(fps),
            output_frame=np.array(output_frame),
            source=np.array(source),
            settings=np.array(settings),
        )


def _remove_stale_temporaries(out_dir: Path) -> None:
    """Delete temporary files a killed run left behind (never complete outputs)."""
    for p in out_dir.glob(".frame_*.tmp"):
        p.unlink(missing_ok=True)
    for p in out_dir.glob(f".{BONES_FILE}.*.tmp"):
        p.unlink(missing_ok=True)


def write_frames(
    out_dir: str | os.PathLike,
    transforms: np.ndarray,
    fps: float,
    write: Callable[[int, Path], None],
    *,
    suffix: str,
    output_frame: str,
    settings: dict[str, object],
    source: str = "",
    resume: bool = True,
    progress: bool = True,
) -> list[Path]:
    """Shared driver: ``bones.npz`` first, then ``write(i, path)`` for each missing frame.

    Frames are skipped only when resuming a run whose ``bones.npz`` holds the same
    transforms and ``settings``; otherwise every frame is (re)written and older
    ``frame_*`` files beyond the new count are removed.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    _remove_stale_temporaries(out_dir)
    bones = out_dir / BONES_FILE
    settings_json = json.dumps({"suffix": suffix, "output_frame": output_frame, **settings}, sort_keys=True)
    resuming = resume and bones.exists()
    if resuming:
        _same_animation(bones, transforms, settings_json)
    else:
        save_bones(bones, transforms, fps, output_frame, source, settings_json)
    paths = [out_dir / (FRAME_PATTERN.format(i) + suffix) for i in range(len(transforms))]
    if not resuming:
        for p in out_dir.glob("frame_*" + suffix):
            if p not in paths:
                p.unlink()
    todo = [i for i, p in enumerate(paths) if not (resuming and p.is_file() and p.stat().st_size > 0)]
    done = len(paths) - len(todo)
    bar = Progress(len(paths), f"{out_dir.name}: ", done=done) if progress else None
    try:
        for i in todo:
            write(i, paths[i])
            done += 1
            if bar:
                bar.update(done)
    finally:
        if bar:
            bar.close()
    return paths


def _prepare(
    rig: Rig, clip: Clip, start: int, stop: int | None, stride: int, fps: float | None, output_frame: str
):
    """The selected frames of ``clip``, their (F, 52, 4, 4) transforms and the rig's weights,
    validated once for every frame (shared by :func:`animate` and :func:`animate_mesh`)."""
    from .skinning import as_weights

    clip = select_frames(clip, start=start, stop=stop, stride=stride, fps=fps)
    transforms = frame_transforms(rig, clip, output_frame=output_frame)
    return clip, transforms, as_weights((rig.weight_indices, rig.weight_values))


def animate(
    gaussians: Gaussians,
    rig: Rig,
    clip: Clip,
    out_dir: str | os.PathLike,
    *,
    start: int = 0,
    stop: int | None = None,
    stride: int = 1,
    fps: float | None = None,
    compact: bool = False,
    method: str = "dqs",
    device: str = "cpu",
    output_frame: str = "canonical",
    resume: bool = True,
    progress: bool = True,
) -> list[Path]:
    """Write the skinned splats of every selected frame as ``out_dir/frame_NNNNN.ply``.

    Args:
        gaussians: the character's splats (the rig's input), N = ``rig.num_points``.
        rig: its rig; clip: a motion retargeted to it (:func:`splatrig.retarget.retarget`).
        start, stop, stride, fps: frame selection on the clip, after resampling to ``fps``.
        compact: leave out the higher SH (and skip rotating it).
        method: ``"dqs"`` (rigid, default) or ``"lbs"``; device: ``"cpu"`` or ``"cuda"``.
        output_frame: ``"canonical"`` or ``"input"`` (see the module docstring).
        resume: skip frames already written by an interrupted run of the same animation.

    Returns:
        The frame paths in order (existing and new).
    """
    if len(gaussians) != rig.num_points:
        raise SplatrigError(
            f"the rig has weights for {rig.num_points} points but the input has {len(gaussians)} splats",
            rig.source or None,
        )
    clip, transforms, weights = _prepare(rig, clip, start, stop, stride, fps, output_frame)

    def write(i: int, path: Path) -> None:
        posed = _skin(gaussians, weights, transforms[i], method=method, device=device, rotate_sh=not compact)
        save_ply(posed, path, compact=compact)

    return write_frames(
        out_dir,
        transforms,
        clip.fps,
        write,
        suffix=".ply",
        output_frame=output_frame,
        settings={"method": method, "compact": compact},
        source=clip.source,
        resume=resume,
        progress=progress,
    )


def animate_mesh(
    mesh: Mesh,
    rig: Rig,
    clip: Clip,
    out_dir: str | os.PathLike,
    *,
    start: int = 0,
    stop: int | None = None,
    stride: int = 1,
    fps: float | None = None,
    method: str = "dqs",
    device: str = "cpu",
    output_frame: str = "canonical",
    file_type: str = "ply",
    resume: bool = True,
    progress: bool = True,
) -> list[Path]:
    """Write the skinned mesh of every selected frame as ``out_dir/frame_NNNNN.<file_type>``.

    Same frame selection, transforms, ``bones.npz`` and resume rules as :func:`animate`;
    each frame holds the posed vertices, skinned normals and the faces (``"ply"`` or
    ``"obj"``, written by trimesh).
    """
    import trimesh

    from .skinning import skin_points

    if len(mesh.vertices) != rig.num_points:
        raise SplatrigError(
            f"the rig has weights for {rig.num_points} points but the mesh has {len(mesh.vertices)} vertices",
            mesh.path or None,
        )
    if file_type not in ("ply", "obj"):
        raise SplatrigError(f"mesh frames are written as 'ply' or 'obj', not {file_type!r}")
    clip, transforms, weights = _prepare(rig, clip, start, stop, stride, fps, output_frame)

    def write(i: int, path: Path) -> None:
        points, normals = skin_points(
            mesh.vertices,
            weights,
            transforms[i].astype(np.float32),
            normals=mesh.normals,
            method=method,
            device=device,
        )
        posed = trimesh.Trimesh(points, mesh.faces, vertex_normals=normals, process=False)
        with atomic_path(path, protect=(mesh.path,) if mesh.path else ()) as tmp:
            posed.export(tmp, file_type=file_type)

    return write_frames(
        out_dir,
        transforms,
        clip.fps,
        write,
        suffix="." + file_type,
        output_frame=output_frame,
        settings={"method": method},
        source=clip.source,
        resume=resume,
        progress=progress,
    )
