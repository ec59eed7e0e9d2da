from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from splatrig.bvh import bundled_motion, format_bvh, load_bvh, parse_bvh
from splatrig.errors import SplatrigError

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
MOTIONS = SHARED / "data" / "motions"

# Root with translation + Z-X-Y rotations; joint A (X-Y order) and joint B (Y-X order),
# each ending in an End Site one unit along +X.
TINY = """HIERARCHY
ROOT Root
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT A
  {
    OFFSET 0 2 0
    CHANNELS 3 Xrotation Yrotation Zrotation
    End Site
    {
      OFFSET 1 0 0
    }
  }
  JOINT B
  {
    OFFSET 0 0 3
    CHANNELS 2 Yrotation Xrotation
    End Site
    {
      OFFSET 1 0 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.5
0 0 0 0 0 0 0 0 0 0 0
1 2 3 90 0 0 90 90 0 90 90
"""


def _write(tmp_path: Path, text: str, name: str = "clip.bvh") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_tiny_bvh_structure(tmp_path):
    m = load_bvh(_write(tmp_path, TINY))
    assert m.names == ["Root", "A", "B"]
    assert m.parents.tolist() == [-1, 0, 0]
    assert [m.rotation_order(j) for j in range(3)] == ["ZXY", "XYZ", "YX"]
    assert m.num_frames == 2 and m.frames.shape == (2, 11) and m.fps == 2.0
    np.testing.assert_array_equal(m.end_sites[1], [1, 0, 0])


def test_tiny_bvh_forward_kinematics_by_hand(tmp_path):
    m = load_bvh(_write(tmp_path, TINY))
    pos = m.world_positions()
    ends = m.end_site_positions()
    # Frame 0: every rotation zero, so positions are summed offsets.
    np.testing.assert_allclose(pos[0], [[0, 0, 0], [0, 2, 0], [0, 0, 3]], atol=1e-12)
    np.testing.assert_allclose(ends[1][0], [1, 2, 0], atol=1e-12)
    # Frame 1: root at (1,2,3) turned 90° about Z (x -> y, y -> -x).
    np.testing.assert_allclose(pos[1, 0], [1, 2, 3], atol=1e-12)
    np.testing.assert_allclose(pos[1, 1], [1 - 2, 2, 3], atol=1e-12)  # offset (0,2,0) -> (-2,0,0)
    np.testing.assert_allclose(pos[1, 2], [1, 2, 3 + 3], atol=1e-12)  # Z offset unchanged by Rz
    # A: R = Rz90 · (Rx90 · Ry90); Ry90 takes +X to -Z, Rx90 takes -Z to +Y, Rz90 takes +Y to -X.
    np.testing.assert_allclose(ends[1][1], pos[1, 1] + [-1, 0, 0], atol=1e-12)
    # B: R = Rz90 · (Ry90 · Rx90); Rx90 keeps +X, Ry90 takes +X to -Z, Rz90 keeps -Z.
    np.testing.assert_allclose(ends[2][1], pos[1, 2] + [0, 0, -1], atol=1e-12)


def test_format_roundtrip(tmp_path):
    m = load_bvh(_write(tmp_path, TINY))
    again = parse_bvh(format_bvh(m))
    assert again.names == m.names and again.channels == m.channels
    np.testing.assert_allclose(again.frames, m.frames)
    np.testing.assert_allclose(again.world_positions(), m.world_positions(), atol=1e-9)


def test_joint_names_may_contain_keywords(tmp_path):
    text = TINY.replace("JOINT B", "JOINT MOTION_B").replace("End Site", "End site", 1).replace("\n", "\r\n")
    m = load_bvh(_write(tmp_path, text))
    assert m.names == ["Root", "A", "MOTION_B"] and m.num_frames == 2 and sorted(m.end_sites) == [1, 2]


def test_repeated_offset_last_wins(tmp_path):
    # cgspeed's CMU files repeat OFFSET inside RightShoulder.
    m = load_bvh(_write(tmp_path, TINY.replace("OFFSET 0 2 0", "OFFSET 9 9 9\n    OFFSET 0 2 0")))
    np.testing.assert_array_equal(m.offsets[1], [0, 2, 0])


BROKEN = {
    "truncated hierarchy": TINY[:120],
    "truncated motion": TINY[:-12],
    "no motion": TINY.split("MOTION")[0],
    "bad channel name": TINY.replace("Yrotation Xrotation\n", "Yrotation Wrotation\n"),
    "channel count mismatch": TINY.replace("CHANNELS 2 Yrotation", "CHANNELS 3 Yrotation"),
    "too many values": TINY.replace("90 90 0 90 90", "90 90 0 90 90 7"),
    "non-numeric": TINY.replace("1 2 3 90", "1 two 3 90"),
    "nan": TINY.replace("1 2 3 90", "1 nan 3 90"),
    "inf offset": TINY.replace("OFFSET 0 2 0", "OFFSET 0 inf 0"),
    "huge frame count": TINY.replace("Frames: 2", "Frames: 999999999999999"),
    "zero frames": TINY.replace("Frames: 2", "Frames: 0"),
    "negative frame time": TINY.replace("Frame Time: 0.5", "Frame Time: -1"),
    "unbalanced braces": TINY.replace("  }\n  JOINT B", "  JOINT B"),
    "duplicate names": TINY.replace("JOINT B", "JOINT A"),
    "no channels": "HIERARCHY\nROOT R\n{\n OFFSET 0 0 0\n}\nMOTION\nFrames: 999999999999\nFrame Time: 1\n",
    "not a bvh": "ply\nformat binary_little_endian 1.0\nend_header\n",
    "empty": "",
}


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_malformed_files_raise_naming_the_file(tmp_path, case):
    path = _write(tmp_path, BROKEN[case], f"{case.replace(' ', '_')}.bvh")
    with pytest.raises(SplatrigError) as err:
        load_bvh(path)
    assert str(path) in str(err.value)


def test_missing_and_binary_files(tmp_path):
    with pytest.raises(SplatrigError, match="no such"):
        load_bvh(tmp_path / "absent.bvh")
    p = tmp_path / "bin.bvh"
    p.write_bytes(b"HIERARCHY\x00\xff" * 10)
    with pytest.raises(SplatrigError, match="bin.bvh"):
        load_bvh(p)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    cut=st.integers(0, len(TINY)),
    flips=st.lists(st.tuples(st.integers(0, len(TINY) - 1), st.binary(min_size=1, max_size=3)), max_size=4),
)
def test_fuzz_truncation_and_byte_noise(tmp_path, cut, flips):
    data = bytearray(TINY.encode()[:cut])
    for pos, junk in flips:
        if pos < len(data):
            data[pos : pos + len(junk)] = junk
    p = tmp_path / "fuzz.bvh"
    p.write_bytes(bytes(data))
    try:
        m = load_bvh(p)
    except SplatrigError as e:
        assert "fuzz.bvh" in str(e)
    else:  # whatever parses must evaluate to finite poses
        assert np.isfinite(m.world_positions()).all()


@settings(max_examples=60, deadline=None)
@given(
    frames=st.integers(-5, 10**18),
    values=st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=30),
)
def test_fuzz_declared_counts_and_values(frames, values):
    head = TINY.split("Frames:")[0]
    text = f"{head}Frames: {frames}\nFrame Time: 0.1\n" + " ".join(map(repr, values)) + "\n"
    try:
        m = parse_bvh(text, "gen.bvh")
    except SplatrigError as e:
        assert "gen.bvh" in str(e)
    else:
        assert m.num_frames == frames and np.isfinite(m.frames).all()


def _need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"shared motion data not found at {path}")
    return path


def test_cmu_cgspeed_clip_loads():
    m = load_bvh(_need(MOTIONS / "cmu" / "02_01.bvh"))
    assert m.num_joints == 31 and round(m.fps) == 120
    assert {m.rotation_order(j) for j in range(31)} == {"ZYX"}
    assert m.num_frames == 344 and m.frames.shape == (344, 96)
    pos = m.world_positions()[0]
    # Frame 0 is a T-pose, Y up: the head is above the hips, left hand at +X far from the body.
    assert pos[m.index("Head"), 1] > pos[m.index("Hips"), 1] + 5
    assert pos[m.index("LeftHand"), 0] - pos[m.index("RightHand"), 0] > 20


@pytest.mark.parametrize(("name", "joints", "frames"), [("walk1.bvh", 75, 14), ("tpose.bvh", 173, 1)])
def test_makehuman_clips_load(name, joints, frames):
    m = load_bvh(_need(MOTIONS / "makehuman" / name))
    assert m.num_joints == joints and m.num_frames == frames and round(m.fps) == 24
    pos = m.world_positions()
    assert np.isfinite(pos).all()
    # Z-up files: the head is far above the feet along Z.
    head = m.index("Head" if "Head" in m.names else "head")
    assert pos[0, head, 2] - pos[0].min(axis=0)[2] > 10


@pytest.mark.parametrize("name", ["walk", "dance", "jump"])
def test_bundled_clips_are_small_30fps_cmu(name):
    path = bundled_motion(name)
    assert path.stat().st_size < 300_000
    m = load_bvh(path)
    assert m.num_joints == 31 and round(m.fps) == 30 and m.num_frames > 60
    assert "NSF EIA-0196217" in (path.parent / "CREDITS").read_text()
    with pytest.raises(SplatrigError, match="no bundled motion"):
        bundled_motion("moonwalk")
