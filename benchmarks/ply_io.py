"""PLY export/import speed of a 1M-splat SH-degree-3 frame against the disk-bandwidth reference.

The reference is ``np.ndarray.tofile`` / ``np.fromfile`` of an array with exactly the
bytes of the frame's body (62 float32 per splat = 248 MB): what the disk and page cache
allow with no conversion. Each timing is the best of ``--repeats`` runs, each into a
fresh file name (old files removed first, so neither side pays for replacing one).
``--fsync`` adds an ``fsync`` to both sides, so the figures include reaching the disk.
``--frames N`` also times a sequence export (N frames to N files, then ``os.sync``), the
sustained case of ``splatrig animate``, where the kernel writes back while we convert.

    python benchmarks/ply_io.py [--splats 1048576] [--repeats 3] [--fsync] [--frames 0] [--dir /tmp]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from splatrig.gaussians import Gaussians, load_ply, save_ply


def _random_frame(n: int, rng: np.random.Generator) -> Gaussians:
    f32 = np.float32
    return Gaussians.from_arrays(
        rng.normal(size=(n, 3)).astype(f32),
        rotations=rng.normal(size=(n, 4)).astype(f32),
        log_scales=rng.normal(-4.0, 1.0, size=(n, 3)).astype(f32),
        opacity_logits=rng.normal(size=n).astype(f32),
        sh_dc=rng.normal(size=(n, 3)).astype(f32),
        sh_rest=rng.normal(0.0, 0.1, size=(n, 15, 3)).astype(f32),
    )


def _sync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _best(fn, repeats: int, before=None) -> tuple[float, float]:
    """Best wall-clock and best CPU (user + system, this process) seconds of ``fn``."""
    wall, cpu = [], []
    for _ in range(repeats):
        if before is not None:
            before()
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return min(wall), min(cpu)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--splats", type=int, default=1 << 20)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--fsync", action="store_true", help="include fsync on both sides")
    parser.add_argument("--frames", type=int, default=0, help="also time a sequence of this many frames")
    parser.add_argument("--dir", default=tempfile.gettempdir(), help="folder for the test files")
    args = parser.parse_args()

    g = _random_frame(args.splats, np.random.default_rng(0))
    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        ply, raw = Path(tmp) / "frame.ply", Path(tmp) / "frame.bin"
        save_ply(g, ply)
        body = np.fromfile(ply, dtype=np.uint8)[ply.stat().st_size - args.splats * 248 :].view(np.float32)
        megabytes = body.nbytes / 1e6

        def clear() -> None:
            for p in (ply, raw):
                p.unlink(missing_ok=True)

        def write_ply() -> None:
            save_ply(g, ply)
            if args.fsync:
                _sync(ply)

        def write_raw() -> None:
            body.tofile(raw)
            if args.fsync:
                _sync(raw)

        t_save = _best(write_ply, args.repeats, clear)
        t_tofile = _best(write_raw, args.repeats, clear)
        save_ply(g, ply)
        body.tofile(raw)
        t_load = _best(lambda: load_ply(ply), args.repeats)
        t_fromfile = _best(lambda: np.fromfile(raw, dtype=np.float32), args.repeats)
        again = Path(tmp) / "again.ply"
        save_ply(load_ply(ply), again)
        identical = again.read_bytes() == ply.read_bytes()
        again.unlink()
        clear()
        os.sync()
        sequence: dict[str, float] = {}
        writers = (
            ("tofile", body.tofile),
            ("save_ply", lambda p: save_ply(g, p)),
        ) * 2  # alternate, best of 2
        for label, write_one in writers if args.frames else ():
            t0 = time.perf_counter()
            for i in range(args.frames):
                write_one(Path(tmp) / f"{label}_{i:05d}.ply")
            os.sync()
            sequence[label] = min(sequence.get(label, np.inf), time.perf_counter() - t0)
            for p in Path(tmp).glob(f"{label}_*"):
                p.unlink()
            os.sync()

    print(f"{args.splats} splats, SH degree 3, {megabytes:.1f} MB per frame, fsync={args.fsync}")
    print("best of", args.repeats, "runs; wall-clock (CPU time of this process)")
    for label, ours, ref in (("write", t_save, t_tofile), ("read", t_load, t_fromfile)):
        mine, theirs = ("save_ply", "tofile") if label == "write" else ("load_ply", "fromfile")
        print(
            f"{label} {mine} {ours[0] * 1e3:6.1f} ms ({ours[1] * 1e3:6.1f}) {megabytes / ours[0]:5.0f} MB/s"
            f" | {theirs} {ref[0] * 1e3:6.1f} ms ({ref[1] * 1e3:6.1f}) {megabytes / ref[0]:5.0f} MB/s"
            f" | ratio {ours[0] / ref[0]:.2f} (CPU {ours[1] / ref[1]:.2f})"
        )
    print(f"round trip load_ply -> save_ply byte-identical: {identical}")
    if args.frames:
        total = megabytes * args.frames
        ours, ref = sequence["save_ply"], sequence["tofile"]
        print(
            f"sequence of {args.frames} frames + sync: save_ply {total / ours:5.0f} MB/s"
            f" | tofile {total / ref:5.0f} MB/s | ratio {ours / ref:.2f}"
        )


if __name__ == "__main__":
    main()
