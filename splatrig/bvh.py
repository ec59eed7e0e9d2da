"""BVH motion capture files: parse the hierarchy and frames, evaluate the skeleton.

A BVH file is a ``HIERARCHY`` of joints (``ROOT`` / ``JOINT`` / ``End Site`` blocks,
each with an ``OFFSET`` from its parent and a ``CHANNELS`` list) followed by ``MOTION``:
``Frames: F``, ``Frame Time: dt`` and F lines of channel values. Rotation channels are
in degrees and compose **in the listed order** (``Zrotation Yrotation Xrotation`` means
``R = Rz · Ry · Rx``, intrinsic), independently per joint. Position channels are added
to the joint's ``OFFSET`` (MakeHuman writes zero-valued position channels on inner
joints; CMU/cgspeed roots have a zero offset, so both readings agree there).

Everything here stays in the file's own axes and units; :mod:`splatrig.retarget`
converts to splatrig's canonical frame once.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import quaternion as quat
from .errors import SplatrigError
from .joint_clip import NamedJoints

#: The six channel names BVH allows.
CHANNEL_NAMES = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
_CANONICAL_CHANNEL = {c.lower(): c for c in CHANNEL_NAMES}
_AXIS = {"X": np.array([1.0, 0.0, 0.0]), "Y": np.array([0.0, 1.0, 0.0]), "Z": np.array([0.0, 0.0, 1.0])}
#: Folder of the small CMU clips shipped with splatrig (see its CREDITS file).
BUNDLED_MOTIONS = Path(__file__).resolve().parent / "data" / "motions"
_TOKEN = re.compile(r"[{}]|[^\s{}]+")
_MAX_DEPTH = 1000
_MAX_JOINTS = 10_000


@dataclass
class Motion(NamedJoints):
    """A parsed BVH clip (file axes and units).

    Attributes:
        names: (J,) joint names, parents before children (file order).
        parents: (J,) int64 parent index, -1 for the root.
        offsets: (J, 3) float64 offset of each joint from its parent, file units.
        channels: per joint, its channel names in file order (e.g.
            ``("Zrotation", "Yrotation", "Xrotation")``); may be empty.
        end_sites: joint index -> (3,) offset of that joint's ``End Site``.
        frames: (F, C) float64 channel values, C = total channel count.
        frame_time: seconds per frame.
        path: the file it was read from ("" if built in memory).
    """

    names: list[str]
    parents: np.ndarray
    offsets: np.ndarray
    channels: list[tuple[str, ...]]
    end_sites: dict[int, np.ndarray]
    frames: np.ndarray
    frame_time: float
    path: str = ""
    _columns: list[np.ndarray] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        starts = np.cumsum([0] + [len(c) for c in self.channels])
        self._columns = [np.arange(starts[j], starts[j + 1]) for j in range(len(self.channels))]

    @property
    def num_frames(self) -> int:
        return int(self.frames.shape[0])

    def rotation_order(self, joint: int) -> str:
        """The joint's rotation axes in file order, e.g. ``"ZYX"`` ("" if none)."""
        return "".join(c[0] for c in self.channels[joint] if c.endswith("rotation"))

    def local_rotations(self) -> np.ndarray:
        """(F, J, 3, 3) float64 rotation of each joint relative to its parent."""
        n_frames = self.num_frames
        q = np.zeros((n_frames, self.num_joints, 4))
        q[..., 0] = 1.0
        for j, chans in enumerate(self.channels):
            for c, col in zip(chans, self._columns[j], strict=True):
                if c.endswith("rotation"):
                    step = quat.from_axis_angle(_AXIS[c[0]], np.deg2rad(self.frames[:, col]))
                    q[:, j] = quat.multiply(q[:, j], step)
        return quat.to_matrix(q)

    def local_translations(self) -> np.ndarray:
        """(F, J, 3) float64 position of each joint in its parent's frame, file units."""
        t = np.broadcast_to(self.offsets, (self.num_frames, self.num_joints, 3)).copy()
        for j, chans in enumerate(self.channels):
            for c, col in zip(chans, self._columns[j], strict=True):
                if c.endswith("position"):
                    t[:, j, "XYZ".index(c[0])] += self.frames[:, col]
        return t

    def world_transforms(self) -> np.ndarray:
        """(F, J, 4, 4) float64 world frame of each joint (rotation, position)."""
        rot, trans = self.local_rotations(), self.local_translations()
        world = np.zeros((self.num_frames, self.num_joints, 4, 4))
        world[..., 3, 3] = 1.0
        for j, p in enumerate(self.parents):
            if p < 0:
                world[:, j, :3, :3] = rot[:, j]
                world[:, j, :3, 3] = trans[:, j]
            else:
                world[:, j, :3, :3] = world[:, p, :3, :3] @ rot[:, j]
                world[:, j, :3, 3] = world[:, p, :3, 3] + np.einsum(
                    "fik,fk->fi", world[:, p, :3, :3], trans[:, j]
                )
        return world

    def world_positions(self) -> np.ndarray:
        """(F, J, 3) float64 world position of each joint, file units."""
        return self.world_transforms()[..., :3, 3]

    def end_site_positions(self) -> dict[int, np.ndarray]:
        """Joint index -> (F, 3) world position of its End Site."""
        world = self.world_transforms()
        return {
            j: world[:, j, :3, 3] + world[:, j, :3, :3] @ off for j, off in sorted(self.end_sites.items())
        }

    def rest_transforms(self) -> np.ndarray:
        """(J, 4, 4) world joint frames with every rotation zero: identity rotations at
        :meth:`rest_positions`."""
        out = np.broadcast_to(np.eye(4), (self.num_joints, 4, 4)).copy()
        out[:, :3, 3] = self.rest_positions()
        return out

    def rest_positions(self) -> np.ndarray:
        """(J, 3) world joint positions with every rotation zero (offsets only)."""
        out = np.zeros((self.num_joints, 3))
        for j, p in enumerate(self.parents):
            out[j] = self.offsets[j] + (out[p] if p >= 0 else 0.0)
        return out


class _Tokens:
    """Hierarchy tokens with the file named in every error."""

    def __init__(self, text: str, path: str) -> None:
        self.items = _TOKEN.findall(text)
        self.pos = 0
        self.path = path

    def fail(self, problem: str) -> SplatrigError:
        return SplatrigError(f"malformed BVH: {problem}", self.path)

    def next(self, what: str) -> str:
        if self.pos >= len(self.items):
            raise self.fail(f"file ends where {what} was expected (truncated?)")
        self.pos += 1
        return self.items[self.pos - 1]

    def expect(self, word: str) -> None:
        got = self.next(repr(word))
        if got != word:
            raise self.fail(f"expected {word!r}, got {got!r}")

    def number(self, what: str) -> float:
        tok = self.next(what)
        try:
            value = float(tok)
        except ValueError:
            raise self.fail(f"{what} is not a number: {tok!r}") from None
        if not math.isfinite(value):
            raise self.fail(f"{what} is not finite: {tok!r}")
        return value


def _parse_hierarchy(tok: _Tokens):
    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[tuple[str, ...]] = []
    end_sites: dict[int, np.ndarray] = {}

    tok.expect("HIERARCHY")
    kind = tok.next("ROOT")
    if kind != "ROOT":
        raise tok.fail(f"expected 'ROOT', got {kind!r}")
    # Explicit stack of open blocks: (joint index or None for an End Site, its parent).
    stack: list[int | None] = []
    parent = -1
    pending: str | None = "ROOT"
    while True:
        if pending is not None:
            if len(stack) >= _MAX_DEPTH or len(names) >= _MAX_JOINTS:
                raise tok.fail("hierarchy too deep or too many joints")
            if pending == "End":
                site = tok.next("'Site'")
                if site.lower() != "site":
                    raise tok.fail(f"expected 'Site' after 'End', got {site!r}")
                tok.expect("{")
                if parent < 0 or parent in end_sites:
                    raise tok.fail("End Site outside a joint or repeated")
                tok.expect("OFFSET")
                end_sites[parent] = np.array([tok.number("End Site OFFSET") for _ in range(3)])
                tok.expect("}")
                pending = None
                continue
            name = tok.next("joint name")
            if name in ("{", "}"):
                raise tok.fail(f"{pending} without a name")
            tok.expect("{")
            j = len(names)
            names.append(name)
            parents.append(parent)
            offsets.append([0.0, 0.0, 0.0])
            channels.append(())
            stack.append(j)
            parent = j
            pending = None
            seen_offset = seen_channels = False
        word = tok.next("OFFSET, CHANNELS, JOINT, End Site or '}'")
        if word == "OFFSET":
            # Some exporters (e.g. cgspeed's CMU conversion) repeat OFFSET; the last wins.
            offsets[parent] = [tok.number(f"OFFSET of {names[parent]!r}") for _ in range(3)]
            seen_offset = True
        elif word == "CHANNELS":
            if seen_channels:
                raise tok.fail(f"joint {names[parent]!r} has two CHANNELS lines")
            count_tok = tok.next("channel count")
            if not count_tok.isdigit() or int(count_tok) > 6:
                raise tok.fail(f"bad channel count {count_tok!r} for joint {names[parent]!r}")
            chans = []
            for _ in range(int(count_tok)):
                c = tok.next("channel name")
                canon = _CANONICAL_CHANNEL.get(c.lower())
                if canon is None:
                    raise tok.fail(f"unknown channel {c!r} for joint {names[parent]!r}")
                if canon in chans:
                    raise tok.fail(f"channel {canon} repeated for joint {names[parent]!r}")
                chans.append(canon)
            channels[parent] = tuple(chans)
            seen_channels = True
        elif word in ("JOINT", "End", "end"):
            if not seen_offset:
                raise tok.fail(f"joint {names[parent]!r} has no OFFSET before its children")
            pending = "End" if word.lower() == "end" else word
        elif word == "}":
            if not seen_offset:
                raise tok.fail(f"joint {names[parent]!r} has no OFFSET")
            stack.pop()
            if not stack:
                if tok.pos != len(tok.items):
                    raise tok.fail(f"unexpected {tok.items[tok.pos]!r} after the root joint")
                break
            parent = stack[-1]
            seen_offset = seen_channels = True
        else:
            raise tok.fail(f"unexpected {word!r} in joint {names[parent]!r}")
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise tok.fail(f"duplicate joint names {dup[:5]}")
    return names, np.array(parents, dtype=np.int64), np.array(offsets), channels, end_sites


_MOTION = re.compile(r"^\s*MOTION\s*$", re.MULTILINE)
_FRAMES = re.compile(r"^\s*Frames\s*:\s*(\S+)\s*$", re.MULTILINE)
_FRAME_TIME = re.compile(r"^\s*Frame\s+Time\s*:\s*(\S+)\s*$", re.MULTILINE)


def _parse_motion(text: str, n_channels: int, path: str) -> tuple[np.ndarray, float]:
    def fail(problem: str) -> SplatrigError:
        return SplatrigError(f"malformed BVH: {problem}", path)

    m_frames = _FRAMES.search(text)
    m_time = _FRAME_TIME.search(text)
    if m_frames is None or m_time is None or m_time.start() < m_frames.end():
        raise fail("MOTION section lacks 'Frames:' followed by 'Frame Time:'")
    if text[: m_frames.start()].strip():
        raise fail(f"unexpected text before 'Frames:': {text[: m_frames.start()].strip()[:40]!r}")
    if not m_frames.group(1).isdigit():
        raise fail(f"bad frame count {m_frames.group(1)!r}")
    n_frames = int(m_frames.group(1))
    if n_frames < 1:
        raise fail("the clip has no frames")
    try:
        frame_time = float(m_time.group(1))
    except ValueError:
        raise fail(f"bad frame time {m_time.group(1)!r}") from None
    if not (math.isfinite(frame_time) and frame_time > 0):
        raise fail(f"frame time must be a positive number, got {m_time.group(1)!r}")
    body = text[m_time.end() :].split()
    # Compare with the values actually present before allocating anything sized by the
    # declared count, so a huge "Frames:" costs nothing.
    if len(body) != n_frames * n_channels:
        lines = [ln for ln in text[m_time.end() :].splitlines() if ln.strip()]
        bad = next((i for i, ln in enumerate(lines) if len(ln.split()) != n_channels), None)
        detail = (
            f"; frame {bad} has {len(lines[bad].split())} values"
            if bad is not None and bad < n_frames
            else ""
        )
        raise fail(
            f"declares {n_frames} frames of {n_channels} channels = {n_frames * n_channels} values, "
            f"found {len(body)}{detail} (truncated or wrong channel count?)"
        )
    try:
        frames = np.array(body, dtype=np.float64).reshape(n_frames, n_channels)
    except ValueError:
        bad_tok = next(t for t in body if not _is_float(t))
        raise fail(f"non-numeric frame value {bad_tok[:40]!r}") from None
    if not np.isfinite(frames).all():
        f, c = np.argwhere(~np.isfinite(frames))[0]
        raise fail(f"frame {f}, channel {c} is {frames[f, c]} (NaN or Inf)")
    return frames, frame_time


def _is_float(tok: str) -> bool:
    try:
        float(tok)
    except ValueError:
        return False
    return True


def parse_bvh(text: str, path: str = "") -> Motion:
    """Parse BVH ``text``; errors name ``path``."""
    motion = _MOTION.search(text)
    if motion is None:
        raise SplatrigError("malformed BVH: no MOTION section (not a BVH file, or truncated)", path)
    head, tail = text[: motion.start()], text[motion.end() :]
    names, parents, offsets, channels, end_sites = _parse_hierarchy(_Tokens(head, path))
    n_channels = sum(len(c) for c in channels)
    if n_channels == 0:
        raise SplatrigError("malformed BVH: no joint has CHANNELS, so there is no motion", path)
    frames, frame_time = _parse_motion(tail, n_channels, path)
    return Motion(names, parents, offsets, channels, end_sites, frames, frame_time, path)


def load_bvh(path: str | os.PathLike) -> Motion:
    """Read a BVH file (any rotation order per joint, End Sites, any joint count).

    Raises :class:`SplatrigError` naming ``path`` for missing, unreadable or malformed
    files (truncated, unknown channel names, wrong value counts, non-numeric or
    non-finite values, impossible frame counts).
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise SplatrigError("no such BVH file", path) from None
    except OSError as e:
        raise SplatrigError(f"cannot read BVH file ({e.strerror})", path) from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        text = data.decode("latin-1")
    if "\x00" in text:
        raise SplatrigError("not a BVH file (binary data)", path)
    return parse_bvh(text, os.fspath(path))


def bundled_motion(name: str) -> Path:
    """Path of a bundled clip by short name (``"walk"``, ``"dance"``, ``"jump"``) or file name."""
    clips = {p.stem.split("_")[-1]: p for p in sorted(BUNDLED_MOTIONS.glob("*.bvh"))}
    path = clips.get(name) or BUNDLED_MOTIONS / name
    if not path.is_file():
        raise SplatrigError(f"no bundled motion {name!r} (have {sorted(clips)})")
    return path


def format_bvh(motion: Motion) -> str:
    """BVH text for ``motion`` (used to vendor trimmed clips and to build test files)."""
    lines = ["HIERARCHY"]
    kids: dict[int, list[int]] = {}
    for j, p in enumerate(motion.parents):
        kids.setdefault(int(p), []).append(j)

    def emit(j: int, depth: int) -> None:
        pad = "\t" * depth
        lines.append(f"{pad}{'ROOT' if motion.parents[j] < 0 else 'JOINT'} {motion.names[j]}")
        lines.append(pad + "{")
        lines.append(f"{pad}\tOFFSET {' '.join(f'{v:.6g}' for v in motion.offsets[j])}")
        if motion.channels[j]:
            lines.append(f"{pad}\tCHANNELS {len(motion.channels[j])} {' '.join(motion.channels[j])}")
        for k in kids.get(j, []):
            emit(k, depth + 1)
        if j in motion.end_sites:
            lines.extend([f"{pad}\tEnd Site", f"{pad}\t{{"])
            lines.append(f"{pad}\t\tOFFSET {' '.join(f'{v:.6g}' for v in motion.end_sites[j])}")
            lines.append(f"{pad}\t}}")
        lines.append(pad + "}")

    for root in kids.get(-1, []):
        emit(root, 0)
    lines += ["MOTION", f"Frames: {motion.num_frames}", f"Frame Time: {motion.frame_time:.8g}"]
    lines += [" ".join(f"{v:.6g}" for v in row) for row in motion.frames]
    return "\n".join(lines) + "\n"
