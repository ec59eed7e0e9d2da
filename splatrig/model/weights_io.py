"""Save and load the network's weights as safetensors (no pickle anywhere).

The shipped file (``splatrig/weights/rignet.safetensors``) holds fp16 tensors and, in
its metadata, the :class:`~splatrig.model.network.NetConfig` as JSON plus free-form
release notes. The same format also comes split into shards of at most ``max_bytes``
each (:func:`save_sharded`), so weights fit through small file-transfer limits. (The
training loop's own resumable checkpoint, with optimizer state, is a torch file in its
run folder and never shipped.)
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import torch

from ..atomic import atomic_path
from ..errors import SplatrigError
from .network import NetConfig, RigModel

DEFAULT_WEIGHTS = Path(__file__).resolve().parents[1] / "weights" / "rignet.safetensors"


def save_weights(
    model: RigModel, path: str | os.PathLike, dtype: torch.dtype = torch.float16, notes: dict | None = None
) -> None:
    """Write the model's parameters (cast to ``dtype``) and config to one safetensors file."""
    from safetensors.torch import save_file

    tensors = {k: v.detach().to("cpu", dtype).contiguous() for k, v in model.state_dict().items()}
    meta = {"format": "splatrig-rignet", "config": model.cfg.to_json(), "notes": json.dumps(notes or {})}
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
    meta = {"format": "splatrig-rignet", "config": model.cfg.to_json(), "notes": json.dumps(notes or {})}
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
        if meta.get("format") != "splatrig-rignet":
            raise SplatrigError(f"not splatrig network weights (format={meta.get('format')!r})", p)
    try:
        model = RigModel(NetConfig.from_json(meta["config"]))
        model.load_state_dict({k: v.float() for k, v in state.items()})
    except (KeyError, TypeError, ValueError, RuntimeError) as e:
        raise SplatrigError(f"weights do not match the network ({e})", paths[0]) from None
    return model.to(device).eval(), json.loads(meta.get("notes", "{}"))
