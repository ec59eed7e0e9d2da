"""Skinning speed: Warp kernels against torch baselines, all on the same device in one run.

1,048,576 splats, 52 bones, k = 4 random influences (sorted by weight, as in rig files),
SH degree 0 and 3. Per device it
prints milliseconds per frame (median over samples after warm-up) for

* Warp DQS (means + rotations), one frame per launch and F frames per launch;
* Warp DQS with SH degree 3 rotated; Warp LBS (means, covariance re-decomposed);
* the public API :func:`splatrig.skinning.skin_frames` end to end (host bone tables included);
* torch dense LBS ``W @ A`` of the means (the smplx way) and torch sparse DQS (eager and
  ``torch.compile``), checked against the Warp output;
* a device copy of the same bytes as the DQS kernel moves (the memory-bound floor);

and the ratios. CUDA timings use CUDA events on torch's current stream (Warp launches on
the same stream); CPU timings use wall-clock time. Usage::

    python benchmarks/skinning.py [--devices cpu,cuda] [--n 1048576] [--frames 8] [--no-compile]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numpy as np
import torch
import warp as wp
from splatrig.kernels import skinning as K

from splatrig import quaternion as Q
from splatrig.factory.dualquat import quaternion_multiply as quat_mul
from splatrig.skeleton import NUM_BONES
from splatrig.skinning import SkinnedFrames, as_weights, skin_frames

BYTES_DQS = 88  # per splat: means 12 + quaternion 16 + indices 16 + weights 16 in; 12 + 16 out
BYTES_SH3 = BYTES_DQS + 2 * 45 * 4


def inputs(n: int, k: int, frames: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = np.tile(np.eye(4), (frames, NUM_BONES, 1, 1))
    t[..., :3, :3] = Q.to_matrix(Q.normalize(rng.normal(size=(frames, NUM_BONES, 4))))
    t[..., :3, 3] = rng.normal(size=(frames, NUM_BONES, 3))
    idx = np.stack([rng.choice(NUM_BONES, k, replace=False) for _ in range(1024)])
    idx = idx[rng.integers(0, 1024, n)].astype(np.int32)
    val = rng.random((n, k)).astype(np.float32)
    val /= val.sum(1, keepdims=True)
    order = np.argsort(-val, axis=1, kind="stable")  # rig files store top-k sorted, descending
    idx, val = np.take_along_axis(idx, order, 1), np.take_along_axis(val, order, 1)
    dense = np.zeros((n, NUM_BONES), np.float32)
    np.put_along_axis(dense, idx.astype(np.int64), val, axis=1)
    return {
        "transforms": t.astype(np.float32),
        "indices": idx,
        "values": val,
        "dense": dense,
        "means": rng.normal(size=(n, 3)).astype(np.float32),
        "rotations": Q.normalize(rng.normal(size=(n, 4))).astype(np.float32),
        "log_scales": rng.uniform(-4, -1, (n, 3)).astype(np.float32),
        "sh_rest": (0.1 * rng.normal(size=(n, 15, 3))).astype(np.float32),
    }


class Clock:
    """Median milliseconds per call of ``fn`` on one device."""

    def __init__(self, device: str, samples: int):
        self.cuda = device.startswith("cuda")
        self.samples = samples

    def __call__(self, fn, per_sample: int = 1, warmup: int = 3) -> float:
        for _ in range(warmup):
            fn()
        self.sync()
        times = []
        for _ in range(self.samples):
            if self.cuda:
                start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
                start.record()
                for _ in range(per_sample):
                    fn()
                end.record()
                end.synchronize()
                times.append(start.elapsed_time(end) / per_sample)
            else:
                t0 = time.perf_counter()
                for _ in range(per_sample):
                    fn()
                times.append((time.perf_counter() - t0) * 1e3 / per_sample)
        return statistics.median(times)

    def sync(self) -> None:
        if self.cuda:
            torch.cuda.synchronize()

    def graph(self, fn, reps: int, stream: wp.Stream):
        """``reps`` calls of ``fn`` (Warp launches) captured in one CUDA graph: timing it
        leaves out Python's launch overhead."""
        fn()
        wp.capture_begin(stream=stream)
        try:
            for _ in range(reps):
                fn()
        finally:
            graph = wp.capture_end(stream=stream)
        return lambda: wp.capture_launch(graph, stream=stream)


def torch_sparse_dqs(idx, w, real, dual, means, quats):
    """Sparse DQS in plain torch (w, x, y, z tables (52, 4)): means and rotations."""
    qr, qd = real[idx], dual[idx]  # (N, k, 4)
    pivot = qr.gather(1, w.argmax(1)[:, None, None].expand(-1, 1, 4))
    s = torch.where((qr * pivot).sum(-1) < 0, -w, w)[..., None]
    br, bd = (s * qr).sum(1), (s * qd).sum(1)
    norm = br.norm(dim=-1, keepdim=True)
    br, bd = br / norm, bd / norm
    w0, v0, wd, vd = br[:, :1], br[:, 1:], bd[:, :1], bd[:, 1:]
    t = 2.0 * (w0 * vd - wd * v0 + torch.cross(v0, vd, dim=-1))
    uv = torch.cross(v0, means, dim=-1)
    return means + 2.0 * (w0 * uv + torch.cross(v0, uv, dim=-1)) + t, quat_mul(br, quats)


def torch_dense_lbs(weights, bones, means):
    """Dense LBS of the means as smplx does it: ``T = W @ A``, then ``T p``."""
    t = (weights @ bones.reshape(NUM_BONES, 16)).reshape(-1, 4, 4)
    return (t[:, :3, :3] @ means[..., None])[..., 0] + t[:, :3, 3]


@wp.kernel
def copy_88_bytes(
    indices: wp.array2d(dtype=wp.int32),
    values: wp.array2d(dtype=wp.float32),
    means: wp.array(dtype=wp.vec3),
    rotations: wp.array(dtype=wp.vec4),
    out_means: wp.array2d(dtype=wp.vec3),
    out_rotations: wp.array2d(dtype=wp.vec4),
):
    """Reads and writes what the DQS kernel does, with no maths: Warp's floor for 88 B/splat."""
    i = wp.tid()
    k = float(indices[i, 0] + indices[i, 1] + indices[i, 2] + indices[i, 3])
    w = values[i, 0] + values[i, 1] + values[i, 2] + values[i, 3]
    out_means[0, i] = means[i] + wp.vec3(1.0e-30 * (k + w))
    out_rotations[0, i] = rotations[i]


def bench_device(device: str, data: dict, frames: int, samples: int, compile_torch: bool) -> dict[str, float]:
    n = len(data["means"])
    tdev = "cuda" if device.startswith("cuda") else "cpu"
    clock = Clock(device, samples)
    per = 20 if clock.cuda else 1
    stream = wp.stream_from_torch(torch.cuda.current_stream()) if clock.cuda else None
    tt = {k: torch.from_numpy(v).to(tdev) for k, v in data.items()}
    res: dict[str, float] = {}

    def show(name: str, ms: float, frames_done: int = 1, nbytes: int | None = None, note: str = "") -> None:
        res[name] = ms / frames_done
        bw = f"  {nbytes * n / (ms / frames_done) / 1e6:7.0f} GB/s" if nbytes else ""
        print(f"  {name:<52s} {ms / frames_done:9.4f} ms/frame{bw}{note}", flush=True)

    def show_warp(name: str, fn, per_sample: int, frames_done: int = 1, nbytes: int | None = None) -> None:
        """Warp launches: on CUDA timed inside a CUDA graph (the Python-launch time in brackets)."""
        ms = clock(fn, per_sample)
        if not clock.cuda:
            return show(name, ms, frames_done, nbytes)
        try:
            graph_ms = clock(clock.graph(fn, per_sample, stream)) / per_sample
        except Exception as e:  # noqa: BLE001 (report and keep the plain timing)
            return show(name, ms, frames_done, nbytes, f"  (graph failed: {type(e).__name__}: {e})")
        show(name, graph_ms, frames_done, nbytes, f"  (python launches {ms / frames_done:.4f})")

    real, dual, scales = K.dqs_tables(data["transforms"])
    w = lambda a, dt: K.as_warp(a, dt, device)  # noqa: E731
    weights = [w(tt["indices"], wp.int32), w(tt["values"], wp.float32), 0]
    src = [w(tt["means"], wp.vec3), w(tt["rotations"], wp.vec4), w(tt["log_scales"], wp.vec3)]
    sh_in = w(tt["sh_rest"], wp.vec3)
    out_m = torch.empty(frames, n, 3, device=tdev)
    out_q = torch.empty(frames, n, 4, device=tdev)
    out_ls = torch.empty(frames, n, 3, device=tdev)
    sh_frames = frames if clock.cuda else 1
    out_sh = torch.empty(sh_frames, n, 15, 3, device=tdev)

    def dqs_args(f: int, sh: bool) -> tuple:
        tab = [w(real[:f], wp.quat), w(dual[:f], wp.quat), w(scales[:f], wp.float32), 0]
        outs = [w(out_m[:f], wp.vec3), w(out_q[:f], wp.vec4), w(out_ls[:f], wp.vec3)]
        if sh:
            return K.dqs_splats_sh, [
                *weights,
                *tab,
                *src,
                sh_in,
                3,
                *K.sh_constants(),
                *outs,
                w(out_sh[:f], wp.vec3),
            ]
        return K.dqs_splats, [*weights, *tab, *src, *outs]

    def warp_run(kernel, args, f: int, fpt: int | None = None):
        return lambda: K.launch(kernel, n, f, args, device, frames_per_thread=fpt, stream=stream)

    cpu_cores = K.cpu_threads()
    threads = [1, cpu_cores] if not clock.cuda and cpu_cores > 1 else [None]
    for nthreads in threads:
        label = "" if nthreads is None else f", {nthreads} thread{'s' if nthreads > 1 else ''}"
        if nthreads is not None:
            os.environ["SPLATRIG_CPU_THREADS"] = str(nthreads)
        kern, args = dqs_args(1, False)
        show_warp(f"warp DQS SH0, 1 frame/launch{label}", warp_run(kern, args, 1), per, nbytes=BYTES_DQS)
        kern, args = dqs_args(frames, False)
        fpts = [1, 2, 4, frames] if clock.cuda else [frames]
        for fpt in fpts:
            name = f"warp DQS SH0, {frames} frames/launch ({fpt}/thread){label}"
            show_warp(name, warp_run(kern, args, frames, fpt), max(1, per // frames), frames)
        kern, args = dqs_args(1, True)
        show_warp(f"warp DQS SH3, 1 frame/launch{label}", warp_run(kern, args, 1), per, nbytes=BYTES_SH3)
        kern, args = dqs_args(sh_frames, True)
        if sh_frames > 1:
            name = f"warp DQS SH3, {sh_frames} frames/launch{label}"
            show_warp(name, warp_run(kern, args, sh_frames), max(1, per // sh_frames), sh_frames)
    os.environ.pop("SPLATRIG_CPU_THREADS", None)

    bones = w(tt["transforms"][:1], wp.mat44)
    lbs_args = [*weights, bones, *src, K.placeholder(wp.vec3, 2, device), 0, *K.sh_constants()]
    lbs_args += [w(out_m[:1], wp.vec3), w(out_q[:1], wp.vec4), w(out_ls[:1], wp.vec3)]
    lbs_args += [K.placeholder(wp.vec3, 3, device)]
    show_warp("warp LBS SH0 (Σ' = AΣAᵀ re-decomposed)", warp_run(K.lbs_splats, lbs_args, 1), per)

    # Where the DQS time goes: the same kernel with spatially coherent weights (splats sorted
    # by their bones, as neighbouring splats of a real character share bones), and a kernel
    # that only moves the same 88 bytes per splat.
    order = np.lexsort(data["indices"].T[::-1])
    coherent = [w(data["indices"][order], wp.int32), w(data["values"][order], wp.float32), 0]
    kern, args = dqs_args(1, False)
    show_warp(
        "warp DQS SH0, 1 frame/launch, coherent weights", warp_run(kern, [*coherent, *args[3:]], 1), per
    )
    copy_args = [weights[0], weights[1], src[0], src[1], w(out_m[:1], wp.vec3), w(out_q[:1], wp.vec4)]
    copy = lambda: wp.launch(copy_88_bytes, dim=n, inputs=copy_args, device=device, stream=stream)  # noqa: E731
    show_warp("warp copy of the same 88 B/splat, no maths", copy, per, nbytes=BYTES_DQS)

    out = SkinnedFrames(out_m[:1], out_q[:1])
    wts = as_weights((tt["indices"], tt["values"]))  # validated once, as a viewer would
    api = lambda: skin_frames(tt["means"], tt["rotations"], wts, tt["transforms"][:1], device=device, out=out)  # noqa: E731
    show("API skin_frames DQS SH0, 1 frame (host tables + checks)", clock(api, max(1, per // 4)))

    # Baselines, checked against the Warp result of frame 0.
    kern, args = dqs_args(1, False)
    K.launch(kern, n, 1, args, device, stream=stream)
    clock.sync()
    want_m, want_q = out_m[0].clone(), out_q[0].clone()
    dq = Q.dual_from_matrix(data["transforms"][0].astype(np.float64)).astype(np.float32)
    treal, tdual = torch.from_numpy(dq[:, :4]).to(tdev), torch.from_numpy(dq[:, 4:]).to(tdev)
    idx_long = tt["indices"].long()
    eager = lambda: torch_sparse_dqs(idx_long, tt["values"], treal, tdual, tt["means"], tt["rotations"])  # noqa: E731
    m, q = eager()
    err = max((m - want_m).abs().max().item(), (q - want_q).abs().max().item())
    show(f"torch sparse DQS, eager (max diff to warp {err:.1e})", clock(eager, max(1, per // 4)))
    if compile_torch:
        t0 = time.perf_counter()
        compiled_fn = torch.compile(torch_sparse_dqs)
        compiled = lambda: compiled_fn(idx_long, tt["values"], treal, tdual, tt["means"], tt["rotations"])  # noqa: E731
        try:
            m, q = compiled()
        except Exception as e:  # noqa: BLE001 (report a missing compiler tool-chain and go on)
            print(f"  torch.compile failed: {type(e).__name__}: {str(e)[:300]}")
        else:
            clock.sync()
            err = max((m - want_m).abs().max().item(), (q - want_q).abs().max().item())
            print(f"  (torch.compile took {time.perf_counter() - t0:.1f} s)")
            show(f"torch sparse DQS, torch.compile (max diff {err:.1e})", clock(compiled, per))
    bones_t = tt["transforms"][0]
    lbs = lambda: torch_dense_lbs(tt["dense"], bones_t, tt["means"])  # noqa: E731
    show("torch dense LBS W @ A (means only, as smplx)", clock(lbs, max(1, per // 4)))
    nbytes = BYTES_DQS * n // 4
    buf = torch.empty(nbytes, dtype=torch.float32, device=tdev)
    dst = torch.empty_like(buf)
    show("device copy of 88 B/splat (memory-bound floor)", clock(lambda: dst.copy_(buf), per))

    one = res[next(k for k in res if k.startswith("warp DQS SH0, 1 frame/launch") and k.endswith(label))]
    print(f"  speed-up of 'warp DQS SH0, 1 frame/launch{label}' over (> 1: Warp is faster):")
    for name, ms in res.items():
        if name.startswith("torch") or name.startswith("device copy"):
            print(f"    {name:<58s} {ms / one:8.2f}x")
    print("  per-frame time of batched launches relative to one frame per launch (< 1: batching is faster):")
    for name, ms in res.items():
        if "frames/launch" in name and name.endswith(label):
            print(f"    {name:<58s} {ms / one:8.2f}")
    return res


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument(
        "--devices", default="cpu,cuda", help="comma list of Warp devices (cuda skipped if absent)"
    )
    p.add_argument("--n", type=int, default=1_048_576)
    p.add_argument("--k", type=int, default=4)
    p.add_argument("--frames", type=int, default=8, help="frames per batched launch (GPU; CPU uses 4)")
    p.add_argument("--samples", type=int, default=9)
    p.add_argument("--no-compile", action="store_true", help="skip the torch.compile baseline")
    a = p.parse_args()
    wp.init()
    print(
        f"splats {a.n}, bones {NUM_BONES}, k {a.k}; warp {wp.__version__}, torch {torch.__version__}, "
        f"{platform.processor() or platform.machine()} x{os.cpu_count()}"
    )
    for device in a.devices.split(","):
        if device.startswith("cuda") and not torch.cuda.is_available():
            print(f"[{device}] skipped: no CUDA device")
            continue
        name = torch.cuda.get_device_name() if device.startswith("cuda") else f"CPU ({os.cpu_count()} cores)"
        frames = a.frames if device.startswith("cuda") else min(a.frames, 4)
        print(f"[{device}] {name}")
        data = inputs(a.n, a.k, frames)
        samples = a.samples if device.startswith("cuda") else 5
        if device.startswith("cuda"):
            with torch.cuda.stream(torch.cuda.Stream()):  # graphs cannot capture the legacy stream
                bench_device(device, data, frames, samples, not a.no_compile)
        else:
            bench_device(device, data, frames, samples, not a.no_compile)


if __name__ == "__main__":
    main()
