"""The browser viewer: a viser server showing a character, its skeleton and its animation.

One background thread draws: whenever the view state changes it re-poses and
re-colours the character and sends it. While a clip plays (or a slider is being
dragged) only ``play_budget`` splats are skinned and sent, because viser resends
whole buffers; once the view has been still for :data:`SETTLE_S` seconds the full
set is drawn. Everything runs on the CPU; the browser needs WebGL only (software
rendering works).
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from splatrig.rigfile import Rig
from splatrig.skeleton import BONE_INDEX, BONE_NAMES

from . import colors as colorings
from .character import MeshCharacter, SplatCharacter, decimation, vertex_colored_glb
from .poses import (
    ANIMATED,
    INPUT,
    REST,
    Pose,
    frame_pose,
    input_pose,
    posed_bones,
    rest_pose,
    transform_points,
)

#: Seconds without a change before the full-resolution set replaces the decimated one.
SETTLE_S = 0.3
#: The character's size in the browser's units. viser sends covariances as float16, whose
#: normal range starts at 6e-5 (a variance of (8 mm)²): splats of a character in metres
#: would lose precision or round to zero, so the scene is drawn scaled to this size.
DISPLAY_SIZE = 100.0
OWN, WEIGHT, DOMINANT = "own colour", "bone weight", "dominant bone"
BONE_RGB = np.array([250, 250, 250], np.uint8)
PICKED_RGB = np.array([230, 0, 200], np.uint8)
#: Opacity (splats: a multiplier) while a skeleton is shown, so the bones inside show through.
XRAY_OPACITY = {"splats": 0.25, "mesh": 0.5}


@dataclass(frozen=True)
class ViewState:
    """What the user asked to see. ``frame`` indexes the clip; ``bone`` the Mixamo-52 order."""

    pose: str = INPUT
    frame: int = 0
    playing: bool = False
    coloring: str = OWN
    bone: int = BONE_INDEX["Hips"]
    skeleton: bool = True
    opacity: float = 1.0


class Viewer:
    """Serve ``character`` (and its ``rig`` / animation ``frames``) at ``url``.

    Args:
        character: what to draw (splats or a mesh); its points are the rig's points.
        rig: the character's rig, or None to show the character alone.
        frames: (F, 52, 4, 4) input-to-frame skinning transforms of a clip, or None.
        fps: the clip's frame rate (the timeline's initial speed).
        export: called with an output folder by the "export frames" button (runs
            the same code as ``splatrig animate``); None hides the button.
        host, port: where to serve (viser moves to the next free port if taken).
        play_budget: most splats sent per frame while playing or scrubbing.
    """

    def __init__(
        self,
        character: SplatCharacter | MeshCharacter,
        rig: Rig | None = None,
        frames: np.ndarray | None = None,
        fps: float = 30.0,
        export: Callable[[Path], str] | None = None,
        host: str = "127.0.0.1",
        port: int = 8080,
        play_budget: int = 100_000,
        default_out: str = "frames",
    ) -> None:
        import viser

        self.character, self.rig, self.frames = character, rig, frames
        self._weights = None if rig is None else (rig.weight_indices, rig.weight_values)
        # While playing: a fixed random subset of the splats (meshes need every vertex).
        self._fast_index = decimation(len(character), play_budget)
        if isinstance(character, SplatCharacter) and len(self._fast_index) < len(character):
            self._fast = character.thinned(self._fast_index)
            self._fast_weights = None if rig is None else tuple(w[self._fast_index] for w in self._weights)
        else:
            self._fast, self._fast_weights = character, self._weights
        self._color_cache: dict[tuple[str, int, bool], np.ndarray] = {}
        self._pose_cache: dict[tuple, object] = {}
        self._cond = threading.Condition()
        opacity = XRAY_OPACITY[character.kind] if rig is not None else 1.0
        self._state, self._version, self._changed_at = ViewState(opacity=opacity), 0, 0.0
        self._drawn: tuple[int, bool] = (-1, False)
        self._stop = threading.Event()
        self._splats = None

        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.host = host
        self.server.gui.configure_theme(show_logo=False, show_share_button=False, control_width="medium")
        self.server.scene.set_up_direction("+y")
        self._unit = self._display_unit()
        self._frame_camera()
        self._build_gui(fps, export, default_out)
        self._build_skeleton()
        self._thread = threading.Thread(target=self._loop, name="splatrig-viewer", daemon=True)
        self._thread.start()

    # ----------------------------------------------------------------- public API

    @property
    def url(self) -> str:
        """The address to open in a browser."""
        host = "localhost" if self.host in ("0.0.0.0", "::", "") else self.host
        return f"http://{host}:{self.server.get_port()}/"

    @property
    def state(self) -> ViewState:
        return self._state

    def select_bone(self, name: str) -> None:
        """Colour by the weights of bone ``name`` (as picking it in the GUI does)."""
        self.gui_bone.value = name

    def set_pose(self, pose: str) -> None:
        """Show ``INPUT``, ``REST`` or ``ANIMATED`` (as the GUI's pose picker does)."""
        self.gui_pose.value = pose

    def wait_drawn(self, timeout: float = 10.0) -> bool:
        """Block until the current state has been sent at full resolution; False on timeout."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while self._drawn != (self._version, True):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
        self.server.flush()
        return True

    def close(self) -> None:
        """Stop drawing and shut the server down."""
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        self._thread.join(timeout=5)
        self.server.stop()

    def serve_forever(self) -> None:
        """Block until Ctrl-C."""
        try:
            while not self._stop.wait(1.0):
                pass
        finally:
            self.close()

    # ------------------------------------------------------------------ building

    def _display_unit(self) -> float:
        """Scale from the character's units to the browser's (see :data:`DISPLAY_SIZE`)."""
        pts = self._input_points(input_pose(self.rig))
        size = float(max(np.percentile(pts, 99, axis=0) - np.percentile(pts, 1, axis=0)))
        return DISPLAY_SIZE / size if size > 0 else 1.0

    def _in_display_units(self, pose: Pose) -> Pose:
        unit = np.diag([self._unit] * 3 + [1.0]).astype(np.float32)
        return replace(pose, display=unit @ pose.display)

    def _frame_camera(self) -> None:
        """Frame the character (and, with a clip, the ground its hips cover) from the front
        (+Z in the canonical frame), or from its left side when the clip travels along Z."""
        pose = self._in_display_units(input_pose(self.rig))
        pts = self._input_points(pose)
        lo, hi = np.percentile(pts, 1, axis=0), np.percentile(pts, 99, axis=0)
        self._scale = float(max(hi - lo)) or 1.0
        side = False
        if self.frames is not None:
            hips = self.rig.heads[BONE_INDEX["Hips"]]
            travel = self._unit * transform_points(self.frames[:, BONE_INDEX["Hips"]], hips)
            travel = travel - transform_points(pose.display, hips)
            lo, hi = lo + np.minimum(travel.min(axis=0), 0), hi + np.maximum(travel.max(axis=0), 0)
            extent = travel.max(axis=0) - travel.min(axis=0)
            side = extent[2] > max(extent[0], 0.5 * self._scale)
        centre, (ex, ey, ez) = (lo + hi) / 2, hi - lo
        # 75° vertical field of view, a landscape window: fit the height, and the width.
        distance = max(1.3 * ey, 0.6 * (ez if side else ex), 1e-6)
        direction = np.array((1.0, 0.08, 0.15) if side else (0.15, 0.08, 1.0))
        cam = self.server.initial_camera
        cam.look_at = tuple(centre)
        cam.position = tuple(centre + direction / np.linalg.norm(direction) * distance)
        cam.up = (0.0, 1.0, 0.0)
        cam.near, cam.far = 0.01 * distance, 100.0 * distance

    def _input_points(self, pose: Pose) -> np.ndarray:
        if isinstance(self.character, SplatCharacter):
            return self.character.posed(pose, None).centers
        return self.character.posed(pose, None)

    def _build_gui(self, fps: float, export: Callable[[Path], str] | None, default_out: str) -> None:
        gui = self.server.gui
        n = len(self.character)
        info = f"**{n:,} {'splats' if self.character.kind == 'splats' else 'vertices'}**"
        if self.rig is not None:
            info += " · 52 bones"
        if self.frames is not None:
            info += f" · clip of {len(self.frames)} frames"
        gui.add_markdown(info)
        self.gui_status = gui.add_markdown("")
        poses = (
            [INPUT]
            + ([REST] if self.rig is not None else [])
            + ([ANIMATED] if self.frames is not None else [])
        )
        self.gui_pose = gui.add_dropdown("Pose", poses, initial_value=INPUT)
        self.gui_pose.on_update(self._on_pose)
        has_rig = self.rig is not None
        self.gui_skeleton = gui.add_checkbox("Skeleton", has_rig, visible=has_rig)
        self.gui_skeleton.on_update(lambda _: self._update(skeleton=self.gui_skeleton.value))
        self.gui_opacity = gui.add_slider("Opacity", 0.05, 1.0, 0.05, self._state.opacity)
        self.gui_opacity.on_update(lambda _: self._update(opacity=float(self.gui_opacity.value)))
        colorings_list = [OWN, WEIGHT, DOMINANT] if has_rig else [OWN]
        self.gui_coloring = gui.add_dropdown("Colour", colorings_list, initial_value=OWN)
        self.gui_coloring.on_update(lambda _: self._update(coloring=self.gui_coloring.value))
        self.gui_bone = gui.add_dropdown("Bone", BONE_NAMES, initial_value="Hips", visible=has_rig)
        self.gui_bone.on_update(self._on_bone)

        has_clip = self.frames is not None
        with gui.add_folder("Timeline", visible=has_clip):
            last = max(len(self.frames) - 1, 1) if has_clip else 1
            self.gui_frame = gui.add_slider("Frame", 0, last, 1, 0)
            self.gui_frame.on_update(lambda _: self._update(frame=int(self.gui_frame.value)))
            self.gui_play = gui.add_button_group("Playback", ["Play", "Pause"])
            self.gui_play.on_click(lambda _: self._on_play(self.gui_play.value == "Play"))
            self.gui_fps = gui.add_number("FPS", round(float(fps), 2), min=1.0, max=120.0, step=1.0)
        with gui.add_folder("Export", visible=has_clip and export is not None):
            self.gui_out = gui.add_text("Folder", default_out)
            self.gui_export = gui.add_button("Export frames")
            self.gui_export_status = gui.add_markdown("")
            if export is not None:
                self.gui_export.on_click(lambda _: self._on_export(export))

    def _build_skeleton(self) -> None:
        import trimesh

        if self.rig is None:
            return
        heads, tails = posed_bones(self.rig, self._in_display_units(input_pose(self.rig)))
        self._bones = self.server.scene.add_line_segments(
            "/skeleton/bones",
            np.stack([heads, tails], axis=1),
            self._bone_colors(self._state.bone),
            thickness=0.008 * self._scale,
        )
        ball = trimesh.creation.icosphere(subdivisions=1, radius=0.014 * self._scale)
        self._joints = self.server.scene.add_batched_meshes_simple(
            "/skeleton/joints",
            ball.vertices.astype(np.float32),
            ball.faces.astype(np.uint32),
            batched_wxyzs=np.tile(np.array([1.0, 0, 0, 0], np.float32), (len(heads), 1)),
            batched_positions=heads,
            batched_colors=(250, 250, 250),
        )

    # ------------------------------------------------------------------ events

    def _update(self, **changes) -> None:
        with self._cond:
            self._state = replace(self._state, **changes)
            self._version += 1
            self._changed_at = time.monotonic()
            self._cond.notify_all()

    def _on_bone(self, _event) -> None:
        changes = {"bone": BONE_INDEX[self.gui_bone.value]}
        if self.rig is not None and self.gui_coloring.value == OWN:
            self.gui_coloring.value = WEIGHT
            changes["coloring"] = WEIGHT
        self._update(**changes)

    def _on_pose(self, _event) -> None:
        pose = self.gui_pose.value
        # The clip only plays in the animated pose: leaving it pauses.
        self._update(pose=pose, **({} if pose == ANIMATED else {"playing": False}))

    def _on_play(self, play: bool) -> None:
        if play and self.gui_pose.value != ANIMATED:
            self.gui_pose.value = ANIMATED
        self._update(playing=play)

    def _on_export(self, export: Callable[[Path], str]) -> None:
        self.gui_export.disabled = True
        self.gui_export_status.content = "Exporting…"
        try:
            self.gui_export_status.content = export(Path(self.gui_out.value).expanduser())
        except Exception as e:  # shown to the user in the panel, the server keeps running
            self.gui_export_status.content = f"Export failed: {e}"
        finally:
            self.gui_export.disabled = False

    # ------------------------------------------------------------------ drawing

    def _loop(self) -> None:
        next_tick = time.monotonic()
        while not self._stop.is_set():
            with self._cond:
                state, version = self._state, self._version
                since_change = time.monotonic() - self._changed_at
                if self._drawn == (version, True) and not state.playing:
                    self._cond.wait(1.0)
                    continue
            now = time.monotonic()
            if state.playing and self.frames is not None and now >= next_tick:
                next_tick = max(next_tick + 1.0 / max(float(self.gui_fps.value), 1.0), now)
                self.gui_frame.value = (state.frame + 1) % len(self.frames)  # -> _update
                continue
            fast = state.playing or since_change < SETTLE_S
            if self._drawn == (version, False) and fast:
                # Already drawn decimated; wait for the next tick, change or settling.
                wait = (next_tick - now) if state.playing else (SETTLE_S - since_change)
                with self._cond:
                    self._cond.wait(max(wait, 0.005))
                continue
            try:
                self._draw(state, full=not fast)
                if self.gui_status.content:
                    self.gui_status.content = ""
            except Exception as e:  # keep serving; say what went wrong, in the panel and the terminal
                self.gui_status.content = f"Drawing failed: {type(e).__name__}: {e}"
                print(f"splatrig view: drawing failed: {type(e).__name__}: {e}", file=sys.stderr)
                fast = False  # do not retry this state
            with self._cond:
                self._drawn = (version, not fast)
                self._cond.notify_all()

    def _pose(self, state: ViewState) -> Pose:
        if state.pose == REST and self.rig is not None:
            pose = rest_pose(self.rig)
        elif state.pose == ANIMATED and self.frames is not None:
            pose = frame_pose(self.frames, min(state.frame, len(self.frames) - 1))
        else:
            pose = input_pose(self.rig)
        return self._in_display_units(pose)

    def _colors(self, state: ViewState, full: bool) -> np.ndarray:
        """(n, 3) colours of the full or the playback set (the last two asked for are kept)."""
        key = (state.coloring, state.bone if state.coloring == WEIGHT else -1, full)
        if key not in self._color_cache:
            if state.coloring == WEIGHT and self.rig is not None:
                c = colorings.heat(colorings.bone_weight(*self._weights, state.bone))
            elif state.coloring == DOMINANT and self.rig is not None:
                c = colorings.dominant_colors(*self._weights)
            else:
                c = self.character.colors
            if not full and len(self._fast_index) < len(c):
                c = c[self._fast_index]
            self._color_cache = {k: v for k, v in self._color_cache.items() if k[2] != full} | {key: c}
        return self._color_cache[key]

    def _posed(self, pose: Pose, full: bool):
        key = (pose.key, full)
        if key not in self._pose_cache:
            if full:
                value = self.character.posed(pose, self._weights)
            else:
                value = self._fast.posed(pose, self._fast_weights)
            self._pose_cache = {k: v for k, v in self._pose_cache.items() if k[1] != full} | {key: value}
        return self._pose_cache[key]

    def _draw(self, state: ViewState, full: bool) -> None:
        pose = self._pose(state)
        rgb = self._colors(state, full)
        posed = self._posed(pose, full)
        if isinstance(self.character, SplatCharacter):
            b, alpha = posed, posed.opacities * np.float32(state.opacity)
            if self._splats is None:
                self._splats = self.server.scene.add_gaussian_splats(
                    "/character", b.centers, b.covariances, rgb, alpha
                )
            else:
                self._splats.set_gaussians(b.centers, b.covariances, rgb, alpha)
        else:
            glb = vertex_colored_glb(posed, self.character.faces, rgb, state.opacity)
            self.server.scene.add_glb("/character", glb)
        if self.rig is not None:
            heads, tails = posed_bones(self.rig, pose)
            with self.server.atomic():
                self._bones.points = np.stack([heads, tails], axis=1)
                self._bones.colors = self._bone_colors(state.bone)
                self._joints.batched_positions = heads
                self._bones.visible = self._joints.visible = state.skeleton

    @staticmethod
    def _bone_colors(picked: int) -> np.ndarray:
        """(52, 2, 3) uint8 segment colours: light bones, the picked one magenta."""
        c = np.tile(BONE_RGB, (len(BONE_NAMES), 2, 1))
        c[picked] = PICKED_RGB
        return c
