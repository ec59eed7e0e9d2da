"""Map a character's own joints to splatrig's Mixamo-52 bones.

Schemes recognised automatically (see ``shared/docs/FORMATS.md``):

* **Mixamo** with any prefix (``mixamorig:Hips``, ``Armature_Zombie:LeftArm``,
  ``mixamorig_Spine``) or none;
* **Unreal** (``pelvis, spine_01, clavicle_l, upperarm_l, thigh_l, calf_l, ball_l``;
  ``.`` or ``_`` before the side letter);
* **Rigify** and metarig-like names (``DEF-upper_arm.L``, ``f_index.01.L``,
  ``FBXASC046`` for ``.``; ``DEF-`` preferred over plain over ``ORG-``; ``MCH-`` never);
* **VRM humanoid** maps (0.x and 1.0), taken from the file itself.

Names exported through Sketchfab carry a numeric suffix (``DEF-spine_02``); a name that
matches nothing is retried without it. Odd rigs get a manual JSON map under
:mod:`splatrig.evaluation.maps` named after the file (``cesiumman.json``)::

    {"bones": {"Node_2": "Hips", ...}, "fold": {"Palm1.L": "LeftHand"}, "extend_auto": false}

``bones`` defines where a Mixamo bone's head is; ``fold`` only sends a joint's weights
to a Mixamo bone; ``extend_auto`` keeps the automatic matches the file does not
override. Every other joint folds into its nearest mapped ancestor (hair, skirts,
twist and IK helpers), or into Hips when none is mapped (METRICS.md).
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import SplatrigError
from ..skeleton import BONE_INDEX, BONE_NAMES, NUM_BONES, PARENTS, children
from .gltf_skin import SkinnedCharacter

MAPS_DIR = Path(__file__).resolve().parent / "maps"

_DIGITS = ("1", "2", "3")
_FINGER_VRM = {"Thumb": "Thumb", "Index": "Index", "Middle": "Middle", "Ring": "Ring", "Little": "Pinky"}


def _vrm_table() -> dict[str, str]:
    t = {"hips": "Hips", "spine": "Spine", "neck": "Neck", "head": "Head"}
    for side, s in (("left", "Left"), ("right", "Right")):
        t |= {
            f"{side}Shoulder": f"{s}Shoulder",
            f"{side}UpperArm": f"{s}Arm",
            f"{side}LowerArm": f"{s}ForeArm",
            f"{side}Hand": f"{s}Hand",
            f"{side}UpperLeg": f"{s}UpLeg",
            f"{side}LowerLeg": f"{s}Leg",
            f"{side}Foot": f"{s}Foot",
            f"{side}Toes": f"{s}ToeBase",
        }
        for vrm, mix in _FINGER_VRM.items():
            # VRM 0.x: Proximal/Intermediate/Distal for every finger; VRM 1.0 thumbs:
            # Metacarpal/Proximal/Distal (resolved in vrm_map).
            for k, part in zip(_DIGITS, ("Proximal", "Intermediate", "Distal"), strict=True):
                t[f"{side}{vrm}{part}"] = f"{s}Hand{mix}{k}"
    return t


_VRM = _vrm_table()

# Side-less base names (lower case, separators '.', '_' and '-' removed) -> Mixamo base.
_UNREAL = {
    "pelvis": "Hips",
    "spine01": "Spine",
    "spine02": "Spine1",
    "spine03": "Spine2",
    "neck01": "Neck",
    "head": "Head",
    "clavicle": "Shoulder",
    "upperarm": "Arm",
    "lowerarm": "ForeArm",
    "hand": "Hand",
    "thigh": "UpLeg",
    "calf": "Leg",
    "foot": "Foot",
    "ball": "ToeBase",
}
_RIGIFY = {
    "spine": "Hips",
    "spine001": "Spine",
    "spine002": "Spine1",
    "spine003": "Spine2",
    "spine004": "Neck",
    "spine006": "Head",
    "hips": "Hips",
    "abdomen": "Spine",
    "abdomen2": "Spine1",
    "chest": "Spine2",
    "neck": "Neck",
    "head": "Head",
    "shoulder": "Shoulder",
    "upperarm": "Arm",
    "forearm": "ForeArm",
    "hand": "Hand",
    "thigh": "UpLeg",
    "shin": "Leg",
    "foot": "Foot",
    "toe": "ToeBase",
}
for _f, _m in (
    ("thumb", "Thumb"),
    ("index", "Index"),
    ("middle", "Middle"),
    ("ring", "Ring"),
    ("pinky", "Pinky"),
):
    for _k in _DIGITS:
        _UNREAL[f"{_f}0{_k}"] = f"Hand{_m}{_k}"
        _RIGIFY[f"{'' if _f == 'thumb' else 'f'}{_f}0{_k}"] = f"Hand{_m}{_k}"

_SIDE_PATTERNS = (
    re.compile(r"^(?P<base>.+?)[._\- ](?P<side>[LlRr])$"),
    re.compile(r"^(?P<side>[LlRr])[._\- ](?P<base>.+)$"),
)


@dataclass
class BoneMap:
    """How one character's joints relate to Mixamo-52.

    Attributes:
        head_joint: (52,) joint index whose bind position is each bone's head, -1 if absent.
        fold: (J,) Mixamo bone receiving each joint's weights.
        end_joint: (52,) joint marking a leaf bone's tail (an unmapped child named End, Top, Tip,
            Nub or ending in 4, as Mixamo's ``LeftHandIndex4``), -1 if none.
        scheme: what produced the map (``"mixamo"``, ``"vrm"``, ``"manual:<file>"``, ...).
    """

    head_joint: np.ndarray
    fold: np.ndarray
    end_joint: np.ndarray
    scheme: str

    @property
    def present(self) -> np.ndarray:
        """(52,) bool: bones the character has."""
        return self.head_joint >= 0


def canonical_name(name: str) -> str:
    """Undo exporter mangling: ``FBXASC046`` -> ``.``, any ``prefix:`` or ``path|`` removed."""
    name = name.replace("FBXASC046", ".").replace("FBXASC032", " ")
    return re.split(r"[:|]", name)[-1]


def _split_side(name: str) -> tuple[str, str]:
    """``"upper_arm.L"`` -> (``"upper_arm"``, ``"Left"``); no side -> (name, "")."""
    for pat in _SIDE_PATTERNS:
        m = pat.match(name)
        if m:
            return m["base"], "Left" if m["side"] in "Ll" else "Right"
    for side in ("Left", "Right"):
        for variant in (side, side.lower()):
            if name.startswith(variant) and len(name) > len(variant):
                return name[len(variant) :].lstrip("._- "), side
    return name, ""


def _squash(base: str) -> str:
    return re.sub(r"[._\- ]", "", base).lower()


def _lookup(name: str, table: dict[str, str]) -> str | None:
    base, side = _split_side(name)
    mix = table.get(_squash(base))
    if mix is None:
        return None
    central = mix in ("Hips", "Spine", "Spine1", "Spine2", "Neck", "Head")
    if central == bool(side):
        return None
    return mix if central else side + mix


def match_names(names: list[str], scheme: str) -> list[tuple[str | None, int]]:
    """Per joint: (Mixamo bone or None, priority) under one naming scheme."""
    out: list[tuple[str | None, int]] = []
    for raw in names:
        name = canonical_name(raw)
        priority = 1
        if scheme == "rigify":
            for prefix, prio in (("DEF-", 2), ("ORG-", 0), ("MCH-", -1)):
                if name.startswith(prefix):
                    name, priority = name[len(prefix) :], prio
        bone = None
        if priority >= 0:
            for candidate in (name, re.sub(r"_\d+$", "", name)):
                if scheme == "mixamo":
                    # Also "mixamorig_LeftArm": importers that turn ':' into '_'.
                    tails = [candidate] + [candidate[m.end() :] for m in re.finditer("_", candidate)]
                    bone = next((t for t in tails if t in BONE_INDEX), None)
                else:
                    bone = _lookup(candidate, _UNREAL if scheme == "unreal" else _RIGIFY)
                if bone:
                    break
        out.append((bone, priority))
    return out


def _resolve(character: SkinnedCharacter, matches: list[tuple[str | None, int]]) -> dict[int, int]:
    """Mixamo bone -> joint, keeping the highest priority, then the shallowest joint."""
    depth = np.zeros(len(character.joint_names), dtype=np.int64)
    for j in range(len(depth)):
        p = character.joint_parents[j]
        while p >= 0:
            depth[j] += 1
            p = character.joint_parents[p]
    best: dict[int, tuple[int, int, int]] = {}
    for j, (bone, prio) in enumerate(matches):
        if bone is None:
            continue
        b = BONE_INDEX[bone]
        key = (-prio, int(depth[j]), j)
        if b not in best or key < best[b]:
            best[b] = key
    return {b: k[2] for b, k in best.items()}


def _vrm_bones(character: SkinnedCharacter) -> dict[int, int]:
    hum = dict(character.humanoid)
    index = {n: j for j, n in enumerate(character.joint_names)}
    # VRM 1.0 thumbs are Metacarpal/Proximal/Distal; 0.x are Proximal/Intermediate/Distal.
    for side in ("left", "right"):
        if f"{side}ThumbMetacarpal" in hum:
            prox = hum.pop(f"{side}ThumbProximal", None)
            hum[f"{side}ThumbIntermediate"] = prox if prox else hum.pop(f"{side}ThumbIntermediate", "")
            hum[f"{side}ThumbProximal"] = hum.pop(f"{side}ThumbMetacarpal")
    table = dict(_VRM)
    # Mixamo has three spine bones, VRM up to three (spine, chest, upperChest); the arms
    # hang off Spine2, so the topmost VRM spine bone present becomes Spine2.
    if "upperChest" in hum:
        table |= {"chest": "Spine1", "upperChest": "Spine2"}
    else:
        table["chest"] = "Spine2"
    out = {}
    for vrm, node in hum.items():
        if vrm in table and node in index:
            out[BONE_INDEX[table[vrm]]] = index[node]
    return out


def _detect(character: SkinnedCharacter) -> tuple[str, dict[int, int]]:
    if character.humanoid:
        return "vrm", _vrm_bones(character)
    best: tuple[str, dict[int, int]] = ("none", {})
    for scheme in ("mixamo", "unreal", "rigify"):
        found = _resolve(character, match_names(character.joint_names, scheme))
        if len(found) > len(best[1]):
            best = (scheme, found)
    return best


def load_map_file(
    path: str | os.PathLike, character: SkinnedCharacter
) -> tuple[dict[int, int], dict[int, int]]:
    """Read a manual map: (bone -> joint for heads, joint -> bone for extra folds)."""
    try:
        spec = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise SplatrigError(f"not a readable bone map ({e})", path) from None
    index = {n: j for j, n in enumerate(character.joint_names)}
    bones, folds = {}, {}
    for section, into in (("bones", bones), ("fold", folds)):
        for joint, bone in spec.get(section, {}).items():
            if bone not in BONE_INDEX:
                raise SplatrigError(f"{section}: {bone!r} is not a Mixamo-52 bone name", path)
            if joint not in index:
                raise SplatrigError(f"{section}: the character has no joint {joint!r}", path)
            if section == "bones":
                into[BONE_INDEX[bone]] = index[joint]
            else:
                into[index[joint]] = BONE_INDEX[bone]
    extend = bool(spec.get("extend_auto", False))
    if BONE_INDEX["Hips"] not in bones and not extend:
        raise SplatrigError("a bone map must map Hips", path)
    return bones, folds, extend


def map_bones(character: SkinnedCharacter, map_file: str | os.PathLike | None = None) -> BoneMap:
    """Build the :class:`BoneMap` of ``character``.

    ``map_file`` defaults to ``maps/<file stem>.json`` when such a file exists.
    Raises :class:`SplatrigError` (naming the character) when no Hips is found.
    """
    default = MAPS_DIR / f"{character.path.stem}.json"
    if map_file is None and default.exists():
        map_file = default
    folds: dict[int, int] = {}
    if map_file is not None:
        bones, folds, extend = load_map_file(map_file, character)
        scheme = f"manual:{Path(map_file).name}"
        if extend:
            auto_scheme, auto = _detect(character)
            bones = {b: j for b, j in auto.items() if j not in bones.values()} | bones
            scheme = f"{auto_scheme}+{scheme}"
    else:
        scheme, bones = _detect(character)
    if BONE_INDEX["Hips"] not in bones:
        raise SplatrigError(
            "cannot map the skeleton to Mixamo-52 (no Hips found); add a map under "
            f"{MAPS_DIR} named {character.path.stem}.json",
            character.path,
        )
    head = np.full(NUM_BONES, -1, dtype=np.int64)
    for b, j in bones.items():
        head[b] = j
    joint_bone = {int(j): b for b, j in bones.items()} | folds
    n = len(character.joint_names)
    fold = np.empty(n, dtype=np.int64)
    for j in range(n):
        k = j
        while k >= 0 and k not in joint_bone:
            k = character.joint_parents[k]
        fold[j] = joint_bone[k] if k >= 0 else BONE_INDEX["Hips"]
    end = np.full(NUM_BONES, -1, dtype=np.int64)
    for b in np.nonzero(head >= 0)[0]:
        if any(head[c] >= 0 for c in _descendants(int(b))):
            continue
        for j in np.nonzero(character.joint_parents == head[b])[0]:
            if (
                re.search(r"(end|top|tip|nub)|4$", character.joint_names[j], re.IGNORECASE)
                and j not in joint_bone
            ):
                end[b] = j
    return BoneMap(head, fold, end, scheme)


def _descendants(bone: int) -> list[int]:
    out, stack = [], children(bone)
    while stack:
        c = stack.pop()
        out.append(c)
        stack.extend(children(c))
    return out


def _main_child(bone: int) -> int | None:
    """The child whose head is ``bone``'s tail (as in TEMPLATE_TAILS), None for leaves."""
    name = BONE_NAMES[bone]
    special = {
        "Hips": "Spine",
        "Spine2": "Neck",
        "LeftHand": "LeftHandMiddle1",
        "RightHand": "RightHandMiddle1",
    }
    if name in special:
        return BONE_INDEX[special[name]]
    kids = children(bone)
    return kids[0] if kids else None


def nearest_present(bone: int, present: np.ndarray) -> int:
    """``bone`` itself if present, else its nearest present ancestor (Hips counts as present)."""
    while bone > 0 and not present[bone]:
        bone = PARENTS[bone]
    return max(int(bone), 0)


def fold_missing(weights: np.ndarray, present: np.ndarray) -> np.ndarray:
    """(N, 52) weights with every absent bone's weight moved to its nearest present ancestor.

    Used on predicted weights before comparing them with a ground truth that lacks
    bones (no fingers, no toes). Hips is always treated as present.
    """
    out = np.array(weights, dtype=np.float64, copy=True)
    for b in range(NUM_BONES - 1, 0, -1):  # children before parents (parents precede children)
        if present[b]:
            continue
        out[:, nearest_present(int(PARENTS[b]), present)] += out[:, b]
        out[:, b] = 0.0
    return out


def ground_truth_weights(character: SkinnedCharacter, bone_map: BoneMap) -> np.ndarray:
    """(V, 52) the character's own weights, every joint folded into its Mixamo bone."""
    dense = character.joint_weights()
    out = np.zeros((dense.shape[0], NUM_BONES))
    np.add.at(out.T, bone_map.fold, dense.T)
    return out


def _chain_tail_bone(bone: int, present: np.ndarray) -> int:
    """The present bone whose head ends ``bone`` (following main children), -1 for leaves."""
    c = _main_child(bone)
    while c is not None:
        if present[c]:
            return c
        c = _main_child(c)
    # The main chain is absent: any present descendant (e.g. a hand with only an index finger).
    for d in _descendants(bone):
        if present[d] and all(not present[a] for a in _between(d, bone)):
            return d
    return -1


def _between(bone: int, ancestor: int) -> list[int]:
    out, p = [], PARENTS[bone]
    while p != ancestor and p >= 0:
        out.append(int(p))
        p = PARENTS[p]
    return out


def _leaf_tail(bone: int, heads: np.ndarray, present: np.ndarray, dominated: np.ndarray) -> np.ndarray:
    """Tail of a leaf bone: its head extended as far as the vertices it dominates reach.

    The direction continues the parent bone; for feet and toes (whose parent bone points
    down) it is the horizontal direction towards the dominated vertices. The reach is
    capped at the parent bone's length (a held axe or a long sleeve must not stretch a
    hand), except for the head, whose hair is part of it.
    """
    p = nearest_present(int(PARENTS[bone]), present) if bone > 0 else -1
    along = heads[bone] - heads[p] if p >= 0 else np.array([0.0, 1.0, 0.0])
    parent_length = float(np.linalg.norm(along))
    name = BONE_NAMES[bone]
    if name.endswith(("Foot", "ToeBase")) and len(dominated):
        along = dominated.mean(0) - heads[bone]
        along[1] = 0.0
    norm = np.linalg.norm(along)
    d = along / norm if norm > 0 else np.array([0.0, 1.0, 0.0])
    reach = (dominated - heads[bone]) @ d if len(dominated) else np.zeros(0)
    extent = float(reach.max()) if reach.size and reach.max() > 0 else 0.5 * parent_length
    if name != "Head" and parent_length > 0:
        extent = min(extent, parent_length)
    return heads[bone] + extent * d


def bind_skeleton(
    character: SkinnedCharacter, bone_map: BoneMap, weights: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(52, 3) heads and tails of the mapped bones in the bind pose (world); absent bones NaN.

    A bone's tail is the head of its next present bone along the chain. A leaf's tail
    is its ``End`` joint if the rig has one, else :func:`_leaf_tail` extends it over the
    vertices it dominates (``weights`` (V, 52), the folded ground-truth weights).
    """
    present = bone_map.present
    pos = character.bind_world[:, :3, 3]
    heads = np.full((NUM_BONES, 3), np.nan)
    heads[present] = pos[bone_map.head_joint[present]]
    tails = np.full((NUM_BONES, 3), np.nan)
    dominant = np.argmax(weights, axis=1)
    for b in np.nonzero(present)[0]:
        nxt = _chain_tail_bone(int(b), present)
        if nxt >= 0:
            tails[b] = heads[nxt]
        elif bone_map.end_joint[b] >= 0:
            tails[b] = pos[bone_map.end_joint[b]]
        else:
            tails[b] = _leaf_tail(int(b), heads, present, character.vertices[dominant == b])
    return heads, tails
