"""Save and load the network's weights as safetensors (no pickle anywhere).

The shipped file (``splatrig/weights/rignet.safetensors``) holds, in its metadata, the
:class:`~splatrig.model.network.NetConfig` as JSON plus free-form release notes, and
its tensors either all in fp16 or, with ``int8=True``, every matrix as int8 with one
fp16 scale per row (symmetric, per output channel: ``w ≈ q * scale[:, None]``, stored as
``NAME`` and ``NAME`` + :data:`SCALE_SUFFIX`) and the rest in fp16 — half the size, for
a rounding error of at most half a step per row (measured against fp16 in the model
card). The same format also comes split into shards of at most ``max_bytes`` each
(:func:`save_sharded`), so weights fit through small file-transfer limits. (The
training loop's own resumable checkpoint, with optimizer state, is a torch file in its
run folder and never shipped.)
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import torch

from ..atomic import atomic_path
from ..errors import SplatrigError
from .network import NetConfig, RigModel

DEFAULT_WEIGHTS = Path(__file__).resolve().parents[1] / "weights" / "rignet.safetensors"
#: The shipped network of the coarse stage and the frame search (:class:`~.infer.Rigger`),
#: an earlier release that picks frames better than the shipped rigging network; the
#: frame search's score weights are calibrated to it.
DEFAULT_SEARCH_WEIGHTS = DEFAULT_WEIGHTS.with_name("rignet_search.safetensors")
#: Key suffix of an int8 matrix's per-row scales.
SCALE_SUFFIX = ".int8_scale"
#: The metadata's ``format`` of every weights file and shard.
FORMAT = "splatrig-rignet"


def _metadata(model: RigModel, notes: dict | None) -> dict[str, str]:
    """Safetensors metadata of a weights file: format, network config, release notes."""
    return {"format": FORMAT, "config": model.cfg.to_json(), "notes": json.dumps(notes or {})}


def quantize_rows(w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(R, C) float matrix -> ((R, C) int8, (R,) fp16 scale) with ``w ≈ q * scale[:, None]``.

    The scale is rounded to fp16 before dividing, so dequantizing with the stored scale
    reproduces exactly the grid the values were rounded to. It is at least fp16's smallest
    normal number (6.1e-5), so an all-zero row stays zero rather than 0/0; rows below
    0.0078 in magnitude get a coarser grid than 1/127 of their largest value (no shipped
    row is that small: their smallest scale is 3.2e-4).
    """
    scale = (w.abs().amax(1) / 127).half().clamp_min(torch.finfo(torch.float16).tiny)
    q = torch.round(w.float() / scale.float()[:, None]).clamp(-127, 127).to(torch.int8)
    return q, scale


def dequantize(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Float32 state dict from a loaded one: int8 matrices times their scales, the rest cast."""
    out = {}
    for k, v in state.items():
        if k.endswith(SCALE_SUFFIX):
            continue
        scale = state.get(k + SCALE_SUFFIX)
        out[k] = v.float() * scale.float()[:, None] if scale is not None else v.float()
    return out


def save_weights(
    model: RigModel,
    path: str | os.PathLike,
    dtype: torch.dtype = torch.float16,
    notes: dict | None = None,
    int8: bool = False,
) -> None:
    """Write the model's parameters (cast to ``dtype``; with ``int8``, matrices as int8 rows
    and their scales) and config to one safetensors file."""
    from safetensors.torch import save_file

    tensors = {}
    for k, v in model.state_dict().items():
        v = v.detach().to("cpu")
        if int8 and v.dim() == 2 and v.is_floating_point():
            tensors[k], tensors[k + SCALE_SUFFIX] = quantize_rows(v)
        else:
            tensors[k] = v.to(dtype).contiguous()
    meta = _metadata(model, notes)
    with atomic_path(path) as tmp:
        save_file(tensors, str(tmp), metadata=meta)


def save_sharded(
    model: RigModel,
    prefix: str | os.PathLike,
    max_bytes: int = 15 << 20,
    notes: dict | None = None,
    dtype: torch.dtype = torch.float32,
) -> list[Path]:
    """Parameters (cast to ``dtype``) in files ``{prefix}.{i}.safetensors`` of at most ``max_bytes`` each."""
    from safetensors.torch import save_file

    state = {k: v.detach().to("cpu", dtype).contiguous() for k, v in model.state_dict().items()}
    shards: list[dict[str, torch.Tensor]] = [{}]
    size = 0
    for k, v in state.items():
        nbytes = v.numel() * v.element_size()
        if size + nbytes > max_bytes and shards[-1]:
            shards.append({})
            size = 0
        shards[-1][k] = v
        size += nbytes
    meta = _metadata(model, notes)
    paths = []
    for i, shard in enumerate(shards):
        p = Path(f"{prefix}.{i}.safetensors")
        with atomic_path(p) as tmp:
            save_file(shard, str(tmp), metadata={**meta, "shard": f"{i}/{len(shards)}"})
        paths.append(p)
    return paths


def load_weights(
    paths: str | os.PathLike | list, device: str | torch.device = "cpu"
) -> tuple[RigModel, dict]:
    """Build the model from one file or a list of shards; returns (model in eval mode, notes)."""
    from safetensors import SafetensorError, safe_open

    paths = [paths] if isinstance(paths, (str, os.PathLike)) else list(paths)
    state: dict[str, torch.Tensor] = {}
    meta: dict[str, str] = {}
    for p in paths:
        try:
            with safe_open(os.fspath(p), framework="pt") as f:
                meta = f.metadata() or {}
                state.update({k: f.get_tensor(k) for k in f.keys()})  # noqa: SIM118
        except FileNotFoundError:
            raise SplatrigError("no such weights file", p) from None
        except (SafetensorError, OSError) as e:
            raise SplatrigError(f"not a readable weights file ({e})", p) from None
        if meta.get("format") != FORMAT:
            raise SplatrigError(f"not splatrig network weights (format={meta.get('format')!r})", p)
    try:
        model = RigModel(NetConfig.from_json(meta["config"]))
        model.load_state_dict(dequantize(state))
    except (KeyError, TypeError, ValueError, RuntimeError) as e:
        raise SplatrigError(f"weights do not match the network ({e})", paths[0]) from None
    return model.to(device).eval(), json.loads(meta.get("notes", "{}"))


def main(argv: list[str] | None = None) -> None:
    """``python -m splatrig.model.weights_io IN... -o OUT [--int8]``: weights (one file or a
    run's exported shards) repacked into one file, notes kept, e.g. to ship a release."""
    ap = argparse.ArgumentParser(description=main.__doc__.splitlines()[0])
    ap.add_argument("inputs", nargs="+", help="weights file or shards")
    ap.add_argument("-o", "--out", required=True)
    ap.add_argument("--int8", action="store_true", help="matrices as int8 rows with fp16 scales")
    args = ap.parse_args(argv)
    try:
        model, notes = load_weights(args.inputs)
    except SplatrigError as e:
        raise SystemExit(f"error: {e}") from None
    save_weights(model, args.out, notes=notes, int8=args.int8)
    print(f"wrote {args.out} ({os.path.getsize(args.out) / 1e6:.1f} MB)")


if __name__ == "__main__":
    main()
