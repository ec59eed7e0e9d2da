"""Train the rigging network on the synthetic factory (GPU, bf16, resumable, DDP-ready).

Run on one GPU::

    python -m splatrig.model.train --asset runs/factory_asset.safetensors --out runs/rig --budget-min 10

or on several with ``torchrun --nproc_per_node=K -m splatrig.model.train ...`` (each
rank draws its own batches; gradients are averaged by DDP; the ranks share one clock for
the schedule and the stop, and must end with the very same parameters, else it raises;
without GPUs the ranks run on the CPU over gloo). The learning-rate schedule
(linear warm-up, cosine decay to 10 %) runs on *training time*, so a run split over
several calls (``--stop-min``) follows one schedule of ``--budget-min`` minutes; it
resumes from ``OUT/ckpt.pt`` (full state), or, where that was lost, from the exported
shards (``--init SHARDS --init-progress``: weights and progress, the optimizer afresh).
``--part coarse`` / ``--part weights`` fine-tune one part alone; ``--part critic`` adds
the frame critic to trained weights and trains it alone (the rest frozen);
``--coarse-turns`` adds the coarse stage's turn classifier (:class:`~.network.CoarseNet`).
Every ``--val-every`` steps the held-out set (fixed seeds, never trained on) is scored
and a row is appended to ``OUT/curve.csv``.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import importlib
import math
import os
import random
import time
from pathlib import Path

import torch
import torch.distributed as dist
from torch import nn

from ..factory.splats import sample_splats
from .geometry import (
    AXIS_TURNS,
    random_rotation,
    rotation_angle,
    rotation_from_6d,
    small_rotation,
    yaw_rotation,
)
from .losses import coarse_loss, fine_loss, metrics, weight_error
from .network import POSED_HEAD, POSED_TAIL, ROT6D, FrameCritic, NetConfig, RigModel
from .postprocess import densify, postprocess
from .targets import BACK_TO_FRONT, QUERIES, TRAIN_AUGMENT, Targets, make_targets
from .weights_io import load_weights, save_sharded

VAL_SEED = 10**9
SKELETON_NOISE = 0.02  # std (normalised units) of the skeleton the weight decoder trains on
PARENT_NOISE = 0.02  # std of the parent values the bone decoder is teacher-forced with
#: A frame within this angle of the true one counts as right for the critic.
CRITIC_RIGHT = math.radians(35.0)
#: Validation of the critic: the true frame, then back to front, upside down, on its side.
CRITIC_CHECKS = (
    torch.eye(3),
    torch.diag(torch.tensor([-1.0, 1.0, -1.0])),
    torch.diag(torch.tensor([1.0, -1.0, -1.0])),
    torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
)


def critic_batch(t: Targets, generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Critic examples from one batch: each sample's uniform points once near its working
    frame (turned by up to 30°) and once turned away, in thirds: by a uniformly random
    rotation; by one of the 23 axis turns (the upside-down, back-to-front and lying-down
    frames the unhinted search offers) plus up to 20°; and about the up axis by 60-300°
    plus up to 10° (the wrong facings the search with an up hint offers, where the critic
    must tell front from back).

    Returns points (2B, N, 3) and labels (2B,) (1 = within ``CRITIC_RIGHT`` of the frame).
    """
    x = t.coarse_points_w
    b, dev = x.shape[0], x.device
    near = small_rotation(b, math.radians(30.0), device=dev, generator=generator)
    turns = AXIS_TURNS.to(dev)[torch.randint(1, 24, (b,), device=dev, generator=generator)]
    turned = turns @ small_rotation(b, math.radians(20.0), device=dev, generator=generator)
    yaw = math.radians(60.0) + torch.rand(b, device=dev, generator=generator) * math.radians(240.0)
    yawed = yaw_rotation(yaw) @ small_rotation(b, math.radians(10.0), device=dev, generator=generator)
    uniform = random_rotation(b, generator=generator, device=dev)
    kind = torch.randint(0, 3, (b,), device=dev, generator=generator)[:, None, None]
    away = torch.where(kind == 0, uniform, torch.where(kind == 1, turned, yawed))
    rot = torch.cat([near, away])
    return torch.cat([x, x]) @ rot.transpose(1, 2), (rotation_angle(rot) < CRITIC_RIGHT).float()


class TrainStep(nn.Module):
    """All losses of one batch in one forward (so DDP sees every parameter).

    ``part`` picks what learns: ``"all"``; ``"coarse"`` (the coarse stage alone, the fine
    stage untouched); or ``"weights"``, where the shape encoder and bone decoder are
    frozen and run free, as at inference, and the weight decoder learns on the skeleton
    the network itself predicts (so it absorbs the bone decoder's errors instead of
    trusting segment distances that are off by a few percent); or ``"critic"``, the frame
    critic alone on the frozen fine encoder (:func:`critic_batch`).

    ``own_skeleton`` (with ``"all"``) has the weight decoder learn, as with ``"weights"``, on
    the skeleton and bone tokens of a free-running bone pass (as at inference) instead of
    the noisy true skeleton, while the bone decoder's own losses stay teacher-forced: a
    fine-tune of the whole network then keeps the decoder suited to the bones it will get.
    """

    PARTS = ("all", "coarse", "weights", "critic")

    def __init__(
        self, model: RigModel, part: str = "all", own_skeleton: bool = False, coarse_turns: bool = False
    ) -> None:
        super().__init__()
        if part not in self.PARTS:
            raise ValueError(f"part must be one of {self.PARTS}, not {part!r}")
        if own_skeleton and part != "all":
            raise ValueError(f"own_skeleton applies to part 'all' only, not {part!r}")
        if coarse_turns and part not in ("all", "coarse"):
            raise ValueError(f"coarse_turns needs a part that trains the coarse stage, not {part!r}")
        self.model = model
        self.part = part
        self.own_skeleton = own_skeleton
        if part == "critic" and model.critic is None:
            model.cfg = dataclasses.replace(model.cfg, critic=True)
            model.critic = FrameCritic(model.cfg.fine.width, model.cfg.fine.heads).to(
                next(model.parameters()).device
            )
        if coarse_turns and model.coarse.turn_head is None:
            model.cfg = dataclasses.replace(model.cfg, coarse_turns=True)
            model.coarse.add_turn_head()
        prefix = {"all": "", "coarse": "coarse.", "weights": "fine.weights.", "critic": "critic."}[part]
        for name, param in model.named_parameters():
            param.requires_grad_(name.startswith(prefix))

    def forward(self, t: Targets) -> dict[str, torch.Tensor]:
        if self.part == "critic":
            x, right = critic_batch(t)
            with torch.no_grad():
                lat = self.model.fine.encoder(x, None)
            logits = self.model.critic(lat)
            return {"critic": nn.functional.binary_cross_entropy_with_logits(logits, right)}
        if self.part != "weights":
            heads, frame, turns = self.model.coarse(t.coarse_points)
            with torch.autocast(t.points.device.type, enabled=False):
                coarse = coarse_loss(heads, frame, turns, t)
            if self.part == "coarse":
                return coarse
        fine = self.model.fine
        if self.part == "weights":
            with torch.no_grad():
                lat, tokens, out = fine(t.points, t.normals)
            skeleton = out[..., :6]
        else:
            teacher = t.bones + PARENT_NOISE * torch.randn_like(t.bones)
            lat, tokens, out = fine(t.points, t.normals, teacher=teacher)
            if self.own_skeleton:
                with torch.no_grad():
                    free = fine.bones(lat)[1]
                # The inference tokens, as one pass given the predicted parents: no gradient
                # runs from the weight loss back through the levels into the bone predictions
                # (with that path the joints drifted, 1.16 -> 1.4-1.7 % in 8 minutes).
                tokens = fine.bones(lat, teacher=free)[0]
                skeleton = free[..., :6]
            else:
                skeleton = t.bones[..., :6] + SKELETON_NOISE * torch.randn_like(t.bones[..., :6])
        ctx = fine.weights.context(lat, tokens)
        bone_ends = skeleton[..., POSED_HEAD], skeleton[..., POSED_TAIL]
        logits = fine.weights(t.query_points, t.query_normals, *bone_ends, ctx)
        with torch.autocast(t.points.device.type, enabled=False):  # losses in fp32
            terms = fine_loss(out.float(), logits.float(), t)
        if self.part == "weights":
            return {"weights": terms["weights"]}
        return {**coarse, **terms}


@torch.no_grad()
def evaluate(model: RigModel, t: Targets) -> dict[str, torch.Tensor]:
    """Free-running validation of both stages on one batch (fine stage in the true frame);
    where the batch has its own weight queries, ``query_weight_err`` scores the weights there."""
    _, frame, turns = model.coarse(t.coarse_points)
    lat, tokens, out = model.fine(t.points, t.normals)
    ctx = model.fine.weights.context(lat, tokens)

    def weights_at(points: torch.Tensor, normals: torch.Tensor) -> torch.Tensor:
        """Post-processed (B, Q, 52) weights of the queries, on the free-running skeleton."""
        logits = model.fine.weights(points, normals, out[..., POSED_HEAD], out[..., POSED_TAIL], ctx)
        with torch.autocast(t.points.device.type, enabled=False):
            return densify(*postprocess(logits.float().softmax(-1)))

    w = weights_at(t.points, t.normals)
    with torch.autocast(t.points.device.type, enabled=False):
        m = metrics(frame.float(), turns, out.float(), w, t)
    if t.query_points is not t.points:
        m["query_weight_err"] = weight_error(weights_at(t.query_points, t.query_normals), t.query_weights)
    # Shown from behind (W turned back to front), does the hips pose-to-rest say so? Right
    # where the predicted rotation lies within 90° of the true one, BACK_TO_FRONT included.
    flip = BACK_TO_FRONT.to(t.points)
    hips = model.fine(t.points @ flip, t.normals @ flip, levels=1)[2][:, 0, ROT6D].float()
    off = rotation_from_6d(hips).transpose(1, 2) @ t.rotations[:, 0] @ flip
    m["back_to_front_acc"] = (rotation_angle(off) < math.pi / 2).float()
    if model.critic is not None:
        # Share of samples whose true frame outscores the three hard wrong ones.
        x = t.coarse_points_w
        scores = [model.critic(model.fine.encoder(x @ r.T.to(x), None)) for r in CRITIC_CHECKS]
        m["critic_acc"] = (torch.stack(scores[1:]).amax(0) < scores[0]).float()
        # ... and the three other facings about the up axis (the choice the hinted search
        # leaves): the quarter turns, and back to front, already scored above.
        quarters = yaw_rotation(torch.tensor([0.5, 1.5], device=x.device) * math.pi)
        facing = [model.critic(model.fine.encoder(x @ r.T, None)) for r in quarters] + [scores[1]]
        m["critic_facing_acc"] = (torch.stack(facing).amax(0) < scores[0]).float()
    return m


def lr_at(progress: float, base: float, warmup: float) -> float:
    """Linear warm-up over the first ``warmup`` share of training, then cosine to 10 %."""
    if progress < warmup:
        return base * progress / warmup
    x = min(1.0, (progress - warmup) / max(1e-9, 1 - warmup))
    return base * (0.1 + 0.45 * (1 + math.cos(math.pi * x)))


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--asset", required=True, help="factory asset (safetensors)")
    p.add_argument(
        "--generator", default="splatrig.factory.generator:TorchGenerator", help="batch source, module:Class"
    )
    p.add_argument("--out", default="runs/rig", help="run folder (checkpoint, curve.csv)")
    p.add_argument("--budget-min", type=float, default=10.0, help="total training minutes of the schedule")
    p.add_argument("--stop-min", type=float, default=None, help="stop this call after so many minutes")
    p.add_argument("--batch", type=int, default=32, help="samples per step per GPU")
    p.add_argument(
        "--pool", type=int, default=8192, help="factory points per sample (hand sample drawn from them)"
    )
    p.add_argument("--hand-share", type=float, default=0.25, help="share of the pool sampled on the hands")
    p.add_argument(
        "--splat-share", type=float, default=0.3, help="share of batches made capture-like splats (splatify)"
    )
    p.add_argument("--reuse", type=int, default=1, help="steps per generated batch (fresh augmentation each)")
    p.add_argument(
        "--data-seed", type=int, default=0, help="first factory seed (a fine-tune sees new characters)"
    )
    p.add_argument("--lr", type=float, default=5e-4)
    p.add_argument("--warmup", type=float, default=0.04, help="share of the budget")
    p.add_argument("--val-every", type=int, default=250)
    p.add_argument("--val-batches", type=int, default=4)
    p.add_argument("--init", nargs="*", default=None, help="weights (file or shards) to start from")
    p.add_argument(
        "--init-progress",
        action="store_true",
        help="continue the schedule where the --init shards' run stopped (its checkpoint lost)",
    )
    p.add_argument("--config", default=None, help="network size as NetConfig JSON (default: NetConfig())")
    p.add_argument(
        "--export", default=None, help="write fp16 weight shards PREFIX.i.safetensors at every checkpoint"
    )
    p.add_argument("--variety", default="", help="factory keyword arguments, k=v,k=v (floats)")
    p.add_argument(
        "--facing-flip",
        type=float,
        default=TRAIN_AUGMENT.facing_flip,
        help="share of samples the fine stage sees back to front (Augment.facing_flip)",
    )
    p.add_argument(
        "--part",
        choices=TrainStep.PARTS,
        default="all",
        help="what learns: everything, the coarse stage alone, the weight decoder alone "
        "(on the network's own predicted skeleton), or the frame critic alone (added if missing)",
    )
    p.add_argument(
        "--own-skeleton",
        action="store_true",
        help="with --part all: the weight decoder learns on the bones the network predicts "
        "free-running (as at inference), not on the noisy true ones",
    )
    p.add_argument(
        "--weight-queries",
        choices=QUERIES,
        default="sample",
        help="where the weight decoder learns: the fine stage's hand-focused sample, as many "
        "area-uniform points instead, or both (targets.make_targets)",
    )
    p.add_argument(
        "--coarse-turns",
        action="store_true",
        help="with --part all or coarse: add the coarse stage's turn classifier where the --init "
        "weights lack it, and train it",
    )
    return p.parse_args(argv)


def _variety(text: str) -> dict[str, float]:
    return {k: float(v) for k, v in (kv.split("=") for kv in text.split(",") if kv)}


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    module, cls = args.generator.split(":")
    generator_cls = getattr(importlib.import_module(module), cls)

    ddp = int(os.environ.get("WORLD_SIZE", "1")) > 1
    if ddp:  # gloo where there is no GPU, so that the same command runs (and is tested) on CPUs
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    rank = dist.get_rank() if ddp else 0
    world = dist.get_world_size() if ddp else 1
    if torch.cuda.is_available():
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
    else:
        device = torch.device("cpu")
    if device.type == "cuda":
        torch.cuda.set_device(device)
        torch.backends.cuda.matmul.allow_tf32 = True
        torch.backends.cudnn.allow_tf32 = True
    state = {"step": 0, "seconds": 0.0, "samples": 0}
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    ckpt_path = out_dir / "ckpt.pt"

    if args.init:
        model, notes = load_weights(args.init, device)
        model.train()
        if args.init_progress:  # shards exported by an earlier call of this run carry its progress
            state = {k: notes.get(k, v) for k, v in state.items()}
    else:
        model = RigModel(NetConfig.from_json(args.config) if args.config else NetConfig()).to(device)
    step_fn = TrainStep(model, part=args.part, own_skeleton=args.own_skeleton, coarse_turns=args.coarse_turns)
    cfg = model.cfg  # after TrainStep, which may add the critic or the turn classifier
    trained = [q for q in model.parameters() if q.requires_grad]
    opt = torch.optim.AdamW(trained, lr=args.lr, betas=(0.9, 0.95), weight_decay=0.01)
    if ckpt_path.exists():
        ck = torch.load(ckpt_path, map_location=device, weights_only=True)
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["opt"])
        state = ck["state"]
    if ddp:
        step_fn = nn.parallel.DistributedDataParallel(
            step_fn, device_ids=[device.index] if device.type == "cuda" else None
        )
    gen = generator_cls(args.asset, device)
    variety = {"hand_share": args.hand_share, **_variety(args.variety)}
    uniform = args.pool - round(args.hand_share * args.pool)
    amp = torch.autocast(device.type, dtype=torch.bfloat16, enabled=device.type == "cuda")
    augment = dataclasses.replace(TRAIN_AUGMENT, facing_flip=args.facing_flip)
    nf = cfg.fine.num_points
    # The critic reads the fine encoder on uniform points, which it takes from the coarse sample.
    nc = nf if args.part == "critic" else cfg.coarse.num_points

    def val_batch(i: int) -> Targets:
        # Seeded sub-sampling too, so that every call of a run scores the very same points.
        rng = torch.Generator(device).manual_seed(VAL_SEED + i)
        sample = gen.sample(args.batch, args.pool, seed=VAL_SEED + i, **variety)
        # Area-uniform queries, whatever --weight-queries: the curve's query_weight_err is
        # spread as the held-out scores are (its weight_err is the hand-focused sample's).
        return make_targets(sample, nc, nf, None, rng, uniform, "uniform")

    val_set = [val_batch(i) for i in range(args.val_batches)] if rank == 0 else []
    curve = out_dir / "curve.csv"
    fields = ["step", "samples", "minutes", "lr", "loss", "joint_pct", "rest_joint_pct", "weight_err",
              "pose_to_rest_pct", "frame_deg", "back_to_front_acc", "query_weight_err",
              "samples_per_s"]  # fmt: skip
    if cfg.critic:
        fields[-1:-1] = ["critic_acc", "critic_facing_acc"]
    if cfg.coarse_turns:
        fields[-1:-1] = ["turn_acc"]

    def validate(loss: float, rate: float, lr: float) -> None:
        model.eval()
        with amp:
            rows = [evaluate(model, t) for t in val_set]
        model.train()
        m = {k: torch.cat([r[k] for r in rows]).float().mean().item() for k in rows[0]}
        row = {"step": state["step"], "samples": state["samples"], "minutes": round(state["seconds"] / 60, 3),
               "lr": f"{lr:.2e}", "loss": round(loss, 5), **{k: round(v, 4) for k, v in m.items()},
               "samples_per_s": round(rate, 1)}  # fmt: skip
        with open(curve, "a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=fields)
            if f.tell() == 0:
                writer.writeheader()
            writer.writerow(row)
        print(" ".join(f"{k}={v}" for k, v in row.items()), flush=True)

    def checkpoint() -> None:
        if rank == 0:
            torch.save({"model": model.state_dict(), "opt": opt.state_dict(), "state": state}, ckpt_path)
            if args.export:
                save_sharded(model, args.export, notes=dict(state), dtype=torch.float16)

    budget = args.budget_min * 60
    stop = (args.stop_min or args.budget_min) * 60
    call_start = time.time()
    batch = None
    losses = []
    rate_t, rate_n = time.time(), 0

    def scheduled_lr() -> float:
        return lr_at(min(1.0, state["seconds"] / budget) if budget > 0 else 1.0, args.lr, args.warmup)

    def slowest(*seconds: float) -> list[float]:
        # Every rank must take the same time-based decisions (the learning rate, when to
        # stop): with its own clock one rank would stop a step early and leave the others
        # waiting in DDP's all-reduce, and different learning rates would part the replicas.
        if not ddp:
            return list(seconds)
        t = torch.tensor(seconds, dtype=torch.float64, device=device)
        dist.all_reduce(t, op=dist.ReduceOp.MAX)
        return t.tolist()

    lr = scheduled_lr()  # what the final row reports when no step runs (a zero budget scores --init)
    call_seconds = 0.0
    while state["seconds"] < budget and call_seconds < stop:
        t0 = time.time()
        lr = scheduled_lr()
        for g in opt.param_groups:
            g["lr"] = lr
        if batch is None or state["step"] % args.reuse == 0:
            seed = args.data_seed + state["step"] * world + rank
            if random.Random(seed).random() < args.splat_share:
                # Capture-like splats; the fine stage's hand cubes then draw on them, as at inference.
                batch, batch_uniform = sample_splats(gen, args.batch, args.pool, seed=seed, **variety), None
            else:
                batch = gen.sample(args.batch, args.pool, seed=seed, **variety)
                batch_uniform = uniform
        t = make_targets(batch, nc, nf, augment, num_uniform=batch_uniform, queries=args.weight_queries)
        with amp:
            terms = step_fn(t)
        loss = sum(terms.values())
        opt.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(trained, 1.0)
        opt.step()
        losses.append(loss.detach())
        state["step"] += 1
        state["samples"] += args.batch * world
        rate_n += args.batch * world
        if device.type == "cuda":
            torch.cuda.synchronize()
        step_seconds, call_seconds = slowest(time.time() - t0, time.time() - call_start)
        state["seconds"] += step_seconds
        paused = state["step"] % args.val_every == 0
        if paused and rank == 0:
            rate = rate_n / (time.time() - rate_t)
            mean_loss = torch.stack(losses).mean().item()
            print("terms " + " ".join(f"{k}={v.item():.4f}" for k, v in terms.items()), flush=True)
            validate(mean_loss, rate, lr)
            losses.clear()
            rate_t, rate_n = time.time(), 0
        if state["step"] % (args.val_every * 4) == 0:
            checkpoint()
        if ddp and paused:
            dist.barrier()  # the others wait for rank 0's scoring here, outside the timed step
    if rank == 0:
        rate = rate_n / max(1e-9, time.time() - rate_t)
        validate(torch.stack(losses).mean().item() if losses else float("nan"), rate, lr)
    checkpoint()
    if ddp:
        check_replicas(model)
        # Tear down together and without DDP's reducer, which holds the group: a rank whose
        # peer had already gone sometimes aborted at exit in gloo ("terminate called
        # without an active exception", 4 of about 65 CPU runs).
        del step_fn
        dist.barrier()
        dist.destroy_process_group()


def check_replicas(model: nn.Module) -> None:
    """Raise RuntimeError unless every DDP rank holds the very same parameters (sum and
    sum of squares of all of them, compared across ranks in two all-reduces)."""
    flat = torch.cat([q.detach().double().flatten() for q in model.parameters()])
    low = torch.stack([flat.sum(), flat.square().sum()])
    high = low.clone()
    dist.all_reduce(low, op=dist.ReduceOp.MIN)
    dist.all_reduce(high, op=dist.ReduceOp.MAX)
    if not torch.equal(low, high):
        raise RuntimeError(
            f"the DDP replicas' parameters differ across ranks ({low.tolist()}, {high.tolist()})"
        )


if __name__ == "__main__":
    main()
