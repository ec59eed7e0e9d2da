"""The GPU character factory: random rigged humanoids as labelled point sets, in plain torch.

:class:`TorchGenerator` reads the asset of :mod:`splatrig.factory.export` and needs
torch only (no anny, no warp); every step runs batched on the asset's device.

Per sample: a random anny body (phenotype + local changes) in MakeHuman's A-pose →
clothes / hair / shoes / hat fitted by the ``.mhclo`` recipe (:mod:`.mhclo`, hidden body
faces removed, weights inherited) → the arms rotated into splatrig's T-pose rest
(dual-quaternion skinning) → optional stylised proportions (per-bone axis scales about
the bone heads, propagated down the tree) and accessories (a stick in a hand, a tail on
the hips) → grounded (lowest point at y = 0, hips at x = z = 0) = the **rest**. Then a
pose (T, A, joint-limited random, motion-capture bank) posed by dual-quaternion
skinning, and a random global similarity into the **input** frame.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field

import torch

from ..skeleton import BONE_NAMES, NUM_BONES
from .accessories import Accessories
from .body import BodyModel, load_asset
from .dualquat import (
    apply_dual,
    blend_dual,
    blend_dual_sparse,
    quaternion_to_matrix,
    rigid_to_dual,
    rotate,
)
from .export import DEFAULT_ASSET, PHENOTYPE_RANGE
from .kinematics import forward_kinematics, t_pose_from_a_pose
from .poses import sample_poses
from .proportions import sample_style_scales, stylise

#: Proxy categories, one garment slot each (at most one item per slot per character).
SLOTS = ("clothes", "shoes", "hair", "hat", "socks")
#: ``part`` codes of the sampled points.
PARTS = ("skin", "eye", *SLOTS, "stick", "tail")
PART_INDEX = {name: i for i, name in enumerate(PARTS)}
#: Sparse skin weights kept per vertex.
WEIGHTS_PER_VERTEX = 8
#: Bones whose points count as "near the hands" for hierarchical sampling.
HAND_BONES = tuple(i for i, n in enumerate(BONE_NAMES) if "Hand" in n)


@dataclass(frozen=True)
class Variety:
    """What :meth:`TorchGenerator.sample` varies, and how often (pass fields as keywords).

    Attributes:
        slot_share: probability of wearing an item of each proxy slot (slots left out: 0).
        stick_share / tail_share: probability of a hand-held stick / a tail.
        stylised_share: probability of stylised proportions; ``max_head_scale`` bounds
            the head scale, ``min_leg_scale`` the leg length scale (from below: chibi
            characters have their hips at a third of their height or lower);
            ``asymmetric_share`` of the stylised ones scale sides apart.
        pose_share: relative shares of T, A, random joint-limited and bank poses.
        extrapolate_share: probability (each) that muscle, weight, height, proportions
            are drawn from the wider box ``PHENOTYPE_RANGE`` instead of 0..1.
        child_share: probability of a child (age 0..0.5, big-head proportions).
        local_changes: mean number of random anny local changes per body (values ±1).
        upright_share / axis_share: global rotation about +Y only / an axis-aligned
            frame change (e.g. Z-up) then a yaw; the rest are uniformly random rotations.
        scale_range: global scale, log-uniform.
        offset_std: global offset per axis, in units of the global scale (metres of rest).
        hand_share: share of points sampled on the hands (the rest: uniform by area).
        low_poly_share: probability of a low-poly character: the rest mesh's vertices
            snapped to their grid cell's centroid (vertex clustering), with a cell size
            drawn log-uniformly from ``low_poly_cell`` (metres), so the surface comes
            out in large flat facets.
        bulky_share / bulk_range: probability (per worn item) of a bulky garment, whose
            offsets from the body surface are multiplied by a factor drawn uniformly from
            ``bulk_range``: cartoon boots with thick soles, padded coats, big hair.
    """

    slot_share: dict[str, float] = field(
        default_factory=lambda: {"clothes": 0.6, "shoes": 0.5, "hair": 0.6, "hat": 0.12, "socks": 0.1}
    )
    stick_share: float = 0.08
    tail_share: float = 0.05
    stylised_share: float = 0.3
    max_head_scale: float = 2.5
    min_leg_scale: float = 0.65
    asymmetric_share: float = 0.15
    pose_share: dict[str, float] = field(
        default_factory=lambda: {"t": 0.1, "a": 0.15, "random": 0.45, "bank": 0.3}
    )
    extrapolate_share: float = 0.25
    child_share: float = 0.2
    local_changes: float = 10.0
    upright_share: float = 0.5
    axis_share: float = 0.25
    scale_range: tuple[float, float] = (0.2, 5.0)
    offset_std: float = 1.0
    hand_share: float = 0.0
    low_poly_share: float = 0.1
    low_poly_cell: tuple[float, float] = (0.015, 0.06)
    bulky_share: float = 0.0
    bulk_range: tuple[float, float] = (1.5, 4.0)


def cluster_vertices(verts: torch.Tensor, valid: torch.Tensor, cell: torch.Tensor) -> torch.Tensor:
    """Vertex clustering: each valid vertex moves to the centroid of the valid vertices of its
    grid cell (a classic mesh decimation; faces inside a cell collapse to zero area).

    Args: verts (B, V, 3), valid (B, V) bool, cell (B,) cell sizes (same units).
    Returns: (B, V, 3); invalid vertices are left where they are.
    """
    b, n, _ = verts.shape
    q = torch.floor(verts / cell[:, None, None]).long()
    q = q - q.amin(1, keepdim=True)
    dims = q.amax(1) + 1  # (B, 3)
    key = (q[..., 0] * dims[:, 1:2] + q[..., 1]) * dims[:, 2:3] + q[..., 2]
    key = key + torch.arange(b, device=verts.device)[:, None] * (key.amax() + 1)
    _, inverse = torch.unique(key.flatten(), return_inverse=True)
    cells = int(inverse.max()) + 1
    w = valid.flatten().to(verts.dtype)
    sums = verts.new_zeros(cells, 3).index_add_(0, inverse, verts.flatten(0, 1) * w[:, None])
    counts = verts.new_zeros(cells).index_add_(0, inverse, w)
    centroid = (sums / counts.clamp_min(1.0)[:, None])[inverse].view(b, n, 3)
    return torch.where(valid[..., None], centroid, verts)


class TorchGenerator:
    """Batched random characters with exact rig ground truth.

    Args:
        asset_path: the ``.safetensors`` of :func:`splatrig.factory.export.build_asset`.
        device: torch device for everything (``"cuda"`` for training).
    """

    def __init__(self, asset_path: str | os.PathLike = DEFAULT_ASSET, device: torch.device | str = "cpu"):
        self.device = torch.device(device)
        t, labels = load_asset(asset_path, self.device)
        self.body = BodyModel(t, labels)
        dev = self.device
        self.n_vertices = self.body.template.shape[0]
        self.skin_faces = t["skin_faces"].long()
        self.skin_part = t["skin_region"].long()
        idx = t["weight_index"].long()
        val = t["weight_value"].float()
        order = val.argsort(dim=1, descending=True)
        pad = WEIGHTS_PER_VERTEX - idx.shape[1]
        self.body_widx = torch.cat([idx.gather(1, order), idx.new_zeros(idx.shape[0], pad)], 1)
        self.body_wval = torch.cat([val.gather(1, order), val.new_zeros(val.shape[0], pad)], 1)
        skin_vertices = torch.zeros(self.n_vertices, dtype=torch.bool, device=dev)
        skin_vertices[self.skin_faces.flatten()] = True
        self.body_valid = skin_vertices
        dominant = self.body_widx[:, 0]
        hand = torch.zeros(NUM_BONES, dtype=torch.bool, device=dev)
        hand[list(HAND_BONES)] = True
        self.skin_hand = hand[dominant[self.skin_faces[:, 0]]]
        self.slots = self._build_slots(t, labels)
        self.bank = t.get("pose_bank")
        self.accessories = Accessories(dev)
        rot = []
        for perm in ((0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)):
            for signs in range(8):
                m = torch.zeros(3, 3)
                for r, c in enumerate(perm):
                    m[r, c] = -1.0 if signs >> r & 1 else 1.0
                if torch.det(m) > 0:
                    rot.append(m)
        self.axis_frames = torch.stack(rot).to(dev)  # (24, 3, 3)

    # ----------------------------------------------------------------- asset set-up
    def _build_slots(self, t: dict[str, torch.Tensor], labels: dict) -> dict[str, dict[str, torch.Tensor]]:
        """Per slot, padded stacks over its items (item 0 = nothing worn)."""
        slots: dict[str, dict[str, torch.Tensor]] = {}
        n_skin = self.skin_faces.shape[0]
        for slot in SLOTS:
            items = [k for k, p in enumerate(labels["proxies"]) if p["category"] == slot]
            p_max = max([t[f"proxy{k}.bind_index"].shape[0] for k in items], default=1)
            f_max = max([t[f"proxy{k}.faces"].shape[0] for k in items], default=1)
            n = len(items) + 1
            s = {
                "bind_index": torch.zeros(n, p_max, 3, dtype=torch.long, device=self.device),
                "bind_weight": torch.zeros(n, p_max, 3, device=self.device),
                "offset": torch.zeros(n, p_max, 3, device=self.device),
                "scale_ref": torch.zeros(n, 3, 2, dtype=torch.long, device=self.device),
                "scale_dist": torch.ones(n, 3, device=self.device),
                "faces": torch.zeros(n, f_max, 3, dtype=torch.long, device=self.device),
                "widx": torch.zeros(n, p_max, WEIGHTS_PER_VERTEX, dtype=torch.long, device=self.device),
                "wval": torch.zeros(n, p_max, WEIGHTS_PER_VERTEX, device=self.device),
                "valid": torch.zeros(n, p_max, dtype=torch.bool, device=self.device),
                "hidden": torch.zeros(n, n_skin, dtype=torch.bool, device=self.device),
            }
            s["wval"][..., 0] = 1.0
            for j, k in enumerate(items, 1):
                p = t[f"proxy{k}.bind_index"].shape[0]
                f = t[f"proxy{k}.faces"].shape[0]
                s["bind_index"][j, :p] = t[f"proxy{k}.bind_index"].long()
                s["bind_weight"][j, :p] = t[f"proxy{k}.bind_weight"].float()
                s["offset"][j, :p] = t[f"proxy{k}.offset"].float()
                s["scale_ref"][j] = t[f"proxy{k}.scale_ref"].long()
                s["scale_dist"][j] = t[f"proxy{k}.scale_dist"].float()
                s["faces"][j, :f] = t[f"proxy{k}.faces"].long()
                s["widx"][j, :p] = t[f"proxy{k}.weight_index"].long()
                s["wval"][j, :p] = t[f"proxy{k}.weight_value"].float()
                s["valid"][j, :p] = True
                s["hidden"][j, t[f"proxy{k}.hidden_faces"].long()] = True
            s["names"] = [labels["proxies"][k]["name"] for k in items]  # type: ignore[assignment]
            slots[slot] = s
        return slots

    @property
    def proxy_names(self) -> dict[str, list[str]]:
        """Item names of each slot (item index i in ``items`` is ``names[i - 1]``, 0 = none)."""
        return {k: list(v["names"]) for k, v in self.slots.items()}

    # ----------------------------------------------------------------- sampling helpers
    def _phenotypes(self, b: int, g: torch.Generator, v: Variety) -> torch.Tensor:
        dev = self.device
        u = torch.rand(b, len(PHENOTYPE_RANGE), generator=g, device=dev)
        labels = self.body.phenotype_labels
        out = u.clone()
        age = labels.index("age")
        child = torch.rand(b, generator=g, device=dev) < v.child_share
        out[:, age] = torch.where(child, 0.5 * u[:, age], 0.5 + 0.5 * u[:, age])
        for name in ("muscle", "weight", "height", "proportions"):
            i = labels.index(name)
            lo, hi = PHENOTYPE_RANGE[name]
            wide = torch.rand(b, generator=g, device=dev) < v.extrapolate_share
            out[:, i] = torch.where(wide, lo + (hi - lo) * u[:, i], u[:, i])
        return out

    def _local_changes(self, b: int, g: torch.Generator, v: Variety) -> torch.Tensor:
        n = len(self.body.local_labels)
        on = torch.rand(b, n, generator=g, device=self.device) < min(1.0, v.local_changes / n)
        return on * (2 * torch.rand(b, n, generator=g, device=self.device) - 1)

    def _global(
        self, b: int, g: torch.Generator, v: Variety
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(B, 3, 3) rotations, (B,) scales, (B, 3) offsets of the input frame."""
        dev = self.device
        yaw = 2 * math.pi * torch.rand(b, generator=g, device=dev)
        c, s = torch.cos(yaw), torch.sin(yaw)
        z, o = torch.zeros_like(c), torch.ones_like(c)
        r_yaw = torch.stack([c, z, s, z, o, z, -s, z, c], -1).reshape(b, 3, 3)
        frame = self.axis_frames[torch.randint(0, 24, (b,), generator=g, device=dev)]
        q = torch.randn(b, 4, generator=g, device=dev)
        r_any = quaternion_to_matrix(q / q.norm(dim=-1, keepdim=True))
        u = torch.rand(b, generator=g, device=dev)[:, None, None]
        r = torch.where(
            u < v.upright_share, r_yaw, torch.where(u < v.upright_share + v.axis_share, frame @ r_yaw, r_any)
        )
        lo, hi = (math.log(x) for x in v.scale_range)
        scale = torch.exp(lo + (hi - lo) * torch.rand(b, generator=g, device=dev))
        offset = v.offset_std * scale[:, None] * torch.randn(b, 3, generator=g, device=dev)
        return r, scale, offset

    def _fit_slot(
        self, slot: dict[str, torch.Tensor], item: torch.Tensor, body: torch.Tensor, bulk: torch.Tensor
    ) -> torch.Tensor:
        """(B, P, 3) fitted vertices of each sample's item of one slot (A-pose rest); ``bulk``
        (B,) scales each item's offsets from the body (1: as modelled)."""
        bsz = body.shape[0]
        ar = torch.arange(bsz, device=self.device)
        ref = slot["scale_ref"][item]  # (B, 3, 2)
        axes = torch.arange(3, device=self.device)
        pa = body[ar[:, None], ref[..., 0], axes]  # (B, 3)
        pb = body[ar[:, None], ref[..., 1], axes]
        scale = (pa - pb).abs() / slot["scale_dist"][item]
        bind = slot["bind_index"][item]  # (B, P, 3)
        corners = body[ar[:, None, None], bind]  # (B, P, 3, 3)
        fitted = (slot["bind_weight"][item][..., None] * corners).sum(2)
        return fitted + slot["offset"][item] * (scale * bulk[:, None])[:, None]

    def _stream(self, seed: int | None, k: int) -> torch.Generator:
        """Random stream ``k`` of a batch: a variety added after the first draws its own, so
        that adding it left every other draw of a seed unchanged."""
        g = torch.Generator(device=self.device)
        if seed is None:
            g.seed()
        else:
            g.manual_seed(int(seed) + (k << 48))
        return g

    def _bulk(self, b: int, seed: int | None, v: Variety) -> torch.Tensor:
        """(B, len(SLOTS)) offset factors of the worn items (:attr:`Variety.bulky_share`)."""
        g = self._stream(seed, 2)
        lo, hi = v.bulk_range
        bulky = torch.rand(b, len(SLOTS), generator=g, device=self.device) < v.bulky_share
        factor = lo + (hi - lo) * torch.rand(b, len(SLOTS), generator=g, device=self.device)
        return torch.where(bulky, factor, torch.ones_like(factor))

    # ----------------------------------------------------------------- the sample
    @torch.no_grad()
    def sample(self, batch_size: int, num_points: int, *, seed: int | None = None, **variety) -> dict:
        """A batch of random characters (see the module docstring for the pipeline).

        Args:
            batch_size: B.
            num_points: N surface samples per character.
            seed: fixes every random choice (same seed, device and arguments → same batch).
            **variety: overrides of :class:`Variety` fields.

        Returns:
            dict of tensors on the generator's device (float32 unless noted), B samples:

            *Input frame* (posed, after the random global similarity):
              ``points`` (B, N, 3) surface samples (area-uniform, then ``hand_share`` of
              N on the hands); ``normals`` (B, N, 3) unit face normals; ``heads`` /
              ``tails`` (B, 52, 3) posed bone ends.
            *Canonical rest* (T-pose, +Y up, facing +Z, left = +X, metres, feet at y = 0,
              hips head at x = z = 0; bone rest frames axis-aligned):
              ``rest_points`` / ``rest_normals`` (B, N, 3); ``rest_heads`` / ``rest_tails``
              (B, 52, 3); ``height`` (B,) rest height in metres; ``surface_area`` (B,)
              rest area of the sampled surface in m².
            *Labels*:
              ``weights`` (B, N, 52) skin weights (sum 1) in ``BONE_NAMES`` order;
              ``pose_to_rest`` (B, 52, 4, 4): maps an input-frame point moved by bone b to
              its rest position (global similarity included); ``canonical_from_input``
              (B, 4, 4): the similarity input → canonical (rotation, scale, offset);
              ``pose_to_rest_dq`` (B, 52, 8): unit dual quaternions (w,x,y,z | w,x,y,z)
              of the rigid canonical-posed → rest part, so that
              ``pose_to_rest = matrix(pose_to_rest_dq) @ canonical_from_input``;
              ``points_rest = DQS(weights, pose_to_rest_dq)(canonical_from_input · points)``
              exactly; ``local_rotations`` (B, 52, 3, 3) the pose relative to the T-pose;
              ``input_scale`` (B,) the global scale (input units per rest metre).
            *Bookkeeping*: ``part`` (B, N) int64 index into :data:`PARTS`; ``items``
              (B, 5) int64 worn item per slot of :data:`SLOTS` (0 = none); ``pose_kind``
              (B,) int64 (0 T, 1 A, 2 random, 3 bank); ``stylised`` (B,) bool.
        """
        v = dataclasses.replace(Variety(), **variety)
        dev = self.device
        g = torch.Generator(device=dev)
        if seed is None:
            g.seed()
        else:
            g.manual_seed(int(seed))
        b = batch_size

        # Body and garments in the A-pose.
        body = self.body.rest_vertices(self._phenotypes(b, g, v), self._local_changes(b, g, v))
        heads_a, tails_a = self.body.bone_ends(body)
        parts_v = [body]
        widx = [self.body_widx.expand(b, -1, -1)]
        wval = [self.body_wval.expand(b, -1, -1)]
        valid = [self.body_valid.expand(b, -1)]
        faces = [self.skin_faces.expand(b, -1, -1)]
        face_part = [self.skin_part.expand(b, -1)]
        hidden = torch.zeros(b, self.skin_faces.shape[0], dtype=torch.bool, device=dev)
        items = []
        base = self.n_vertices
        bulk = self._bulk(b, seed, v)
        for k, slot_name in enumerate(SLOTS):
            slot = self.slots[slot_name]
            n_items = slot["valid"].shape[0] - 1
            wear = torch.rand(b, generator=g, device=dev) < v.slot_share.get(slot_name, 0.0)
            pick = torch.randint(1, max(n_items, 1) + 1, (b,), generator=g, device=dev)
            item = torch.where(wear & (n_items > 0), pick, torch.zeros_like(pick))
            items.append(item)
            parts_v.append(self._fit_slot(slot, item, body, bulk[:, k]))
            widx.append(slot["widx"][item])
            wval.append(slot["wval"][item])
            valid.append(slot["valid"][item])
            f = slot["faces"][item]
            faces.append(f + base)
            face_part.append(torch.full(f.shape[:2], PART_INDEX[slot_name], device=dev))
            hidden |= slot["hidden"][item]
            base += slot["valid"].shape[1]
        verts = torch.cat(parts_v, 1)
        widx_t = torch.cat(widx, 1)
        wval_t = torch.cat(wval, 1)
        valid_t = torch.cat(valid, 1)

        # A-pose -> T-pose rest, then stylised proportions.
        rot_at, heads, tails = t_pose_from_a_pose(heads_a, tails_a)
        dq_at = rigid_to_dual(rot_at, heads - (rot_at @ heads_a[..., None])[..., 0])
        verts = apply_dual(blend_dual_sparse(widx_t, wval_t, dq_at), verts)
        scale = sample_style_scales(
            b, g, dev, v.stylised_share, v.asymmetric_share, v.max_head_scale, v.min_leg_scale
        )
        verts, heads, tails = stylise(verts, widx_t, wval_t, heads, tails, scale)
        stylised = (scale != 1).any(-1).any(-1)

        # Accessories, rigid on a hand / the hips, built in the rest.
        back = torch.where(valid_t, verts[..., 2], torch.finfo(verts.dtype).max).amin(1)
        for acc in self.accessories.build(g, heads, tails, back, v.stick_share, v.tail_share):
            n_acc = acc.vertices.shape[1]
            faces.append(acc.faces.expand(b, -1, -1) + verts.shape[1])
            face_part.append(torch.full((b, acc.faces.shape[0]), PART_INDEX[acc.part], device=dev))
            verts = torch.cat([verts, acc.vertices], 1)
            rigid_index = torch.zeros(b, n_acc, WEIGHTS_PER_VERTEX, dtype=torch.long, device=dev)
            rigid_index[..., 0] = acc.bone[:, None]
            rigid_value = torch.zeros(b, n_acc, WEIGHTS_PER_VERTEX, device=dev)
            rigid_value[..., 0] = 1.0
            widx_t = torch.cat([widx_t, rigid_index], 1)
            wval_t = torch.cat([wval_t, rigid_value], 1)
            valid_t = torch.cat([valid_t, acc.present[:, None].expand(b, n_acc)], 1)

        # Low-poly characters: decimated by vertex clustering (weights stay per vertex),
        # before grounding, so that a low-poly rest stands on y = 0 too.
        g_low = self._stream(seed, 1)
        low = torch.rand(b, generator=g_low, device=dev) < v.low_poly_share
        if low.any():
            lo, hi = (math.log(c) for c in v.low_poly_cell)
            cell = torch.exp(lo + (hi - lo) * torch.rand(b, generator=g_low, device=dev))
            verts = cluster_vertices(verts, valid_t & low[:, None], cell)  # others: unmoved

        # Ground the rest: lowest valid vertex at y = 0, hips head at x = z = 0.
        big = torch.finfo(verts.dtype).max
        floor = torch.where(valid_t, verts[..., 1], big).amin(1)
        top = torch.where(valid_t, verts[..., 1], -big).amax(1)
        shift = torch.stack([-heads[:, 0, 0], -floor, -heads[:, 0, 2]], -1)[:, None]
        verts, heads, tails = verts + shift, heads + shift, tails + shift

        # Surface samples in the rest.
        faces_t = torch.cat(faces, 1)
        part_t = torch.cat(face_part, 1)
        ar = torch.arange(b, device=dev)[:, None]
        tri = verts[ar[..., None], faces_t]  # (B, F, 3, 3)
        cross = torch.linalg.cross(tri[:, :, 1] - tri[:, :, 0], tri[:, :, 2] - tri[:, :, 0], dim=-1)
        area = 0.5 * cross.norm(dim=-1)
        n_skin = self.skin_faces.shape[0]
        area[:, :n_skin] = area[:, :n_skin] * ~hidden
        n_hand = int(round(v.hand_share * num_points))
        face_id = torch.multinomial(area, num_points - n_hand, replacement=True, generator=g)
        if n_hand:
            hand_area = area[:, :n_skin] * self.skin_hand
            face_id = torch.cat(
                [face_id, torch.multinomial(hand_area, n_hand, replacement=True, generator=g)], 1
            )
        r1 = torch.rand(b, num_points, 1, generator=g, device=dev).sqrt()
        r2 = torch.rand(b, num_points, 1, generator=g, device=dev)
        bary = torch.cat([1 - r1, r1 * (1 - r2), r1 * r2], -1)  # (B, N, 3)
        pf = torch.gather(faces_t, 1, face_id[..., None].expand(-1, -1, 3))  # (B, N, 3)
        corner = verts[ar[..., None], pf]  # (B, N, 3, 3)
        rest_points = (bary[..., None] * corner).sum(2)
        normal = torch.gather(cross, 1, face_id[..., None].expand(-1, -1, 3))
        rest_normals = normal / normal.norm(dim=-1, keepdim=True).clamp_min(1e-20)
        weights = torch.zeros(b, num_points, NUM_BONES, device=dev)
        weights.scatter_add_(
            2,
            widx_t[ar[..., None], pf].flatten(2),
            (bary[..., None] * wval_t[ar[..., None], pf]).flatten(2),
        )
        weights = weights / weights.sum(-1, keepdim=True)

        # Pose (dual-quaternion skinning), then the global similarity.
        local, kind = sample_poses(b, g, dev, self.bank, v.pose_share)
        world_rot, world_pos = forward_kinematics(heads, local)
        skin_t = world_pos - (world_rot @ heads[..., None])[..., 0]
        dq = rigid_to_dual(world_rot, skin_t)
        point_dq = blend_dual(weights, dq, weights.argmax(-1))
        posed = apply_dual(point_dq, rest_points)
        posed_normals = rotate(point_dq[..., :4], rest_normals)
        posed_tails = (world_rot @ (tails - heads)[..., None])[..., 0] + world_pos

        g_rot, g_scale, g_off = self._global(b, g, v)

        def to_input(x: torch.Tensor) -> torch.Tensor:
            return g_scale[:, None, None] * (x @ g_rot.transpose(1, 2)) + g_off[:, None]

        canonical_from_input = torch.zeros(b, 4, 4, device=dev)
        canonical_from_input[:, :3, :3] = g_rot.transpose(1, 2) / g_scale[:, None, None]
        canonical_from_input[:, :3, 3] = -(canonical_from_input[:, :3, :3] @ g_off[..., None])[..., 0]
        canonical_from_input[:, 3, 3] = 1.0
        inv_rot = world_rot.transpose(-1, -2)
        inv_t = heads - (inv_rot @ world_pos[..., None])[..., 0]
        rest_from_posed = torch.zeros(b, NUM_BONES, 4, 4, device=dev)
        rest_from_posed[..., :3, :3] = inv_rot
        rest_from_posed[..., :3, 3] = inv_t
        rest_from_posed[..., 3, 3] = 1.0
        return {
            "points": to_input(posed),
            "normals": posed_normals @ g_rot.transpose(1, 2),
            "weights": weights,
            "heads": to_input(world_pos),
            "tails": to_input(posed_tails),
            "rest_points": rest_points,
            "rest_normals": rest_normals,
            "rest_heads": heads,
            "rest_tails": tails,
            "pose_to_rest": rest_from_posed @ canonical_from_input[:, None],
            "pose_to_rest_dq": rigid_to_dual(inv_rot, inv_t),
            "canonical_from_input": canonical_from_input,
            "local_rotations": local,
            "input_scale": g_scale,
            "height": top - floor,
            "surface_area": area.sum(1),
            "part": torch.gather(part_t, 1, face_id),
            "items": torch.stack(items, 1),
            "pose_kind": kind,
            "stylised": stylised,
        }
