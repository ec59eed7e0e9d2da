"""Runs inside Blender: automatic (bone heat) weights for a mesh and a given skeleton.

Usage: ``blender -b --factory-startup --python blender_weights.py -- IN.npz OUT.npz``.
``IN.npz`` holds ``vertices`` (V, 3), ``faces`` (F, 3), ``heads``/``tails`` (B, 3),
``parents`` (B,) and ``names`` (B,). The mesh is first separated into loose parts
(bone heat fails on most single-object game characters otherwise, METRICS.md), then
every part is parented to the armature with automatic weights. ``OUT.npz`` gets
``weights`` (V, B), zero rows where Blender left a vertex unweighted.

Only ``bpy`` and ``numpy`` are imported: this file must not depend on splatrig.
"""

import sys

import bpy
import numpy as np


def main(src: str, dst: str) -> None:
    data = np.load(src)
    verts, faces = data["vertices"], data["faces"]
    heads, tails, parents = data["heads"], data["tails"], data["parents"]
    names = [str(n) for n in data["names"]]
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene

    mesh = bpy.data.meshes.new("character")
    mesh.from_pydata(verts.tolist(), [], faces.tolist())
    mesh.update()
    original = mesh.attributes.new("original_index", "INT", "POINT")
    original.data.foreach_set("value", np.arange(len(verts), dtype=np.int32))
    obj = bpy.data.objects.new("character", mesh)
    scene.collection.objects.link(obj)

    arm_data = bpy.data.armatures.new("skeleton")
    arm = bpy.data.objects.new("skeleton", arm_data)
    scene.collection.objects.link(arm)
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    bones = []
    for name, h, t in zip(names, heads, tails, strict=True):
        eb = arm_data.edit_bones.new(name)
        eb.head, eb.tail = h.tolist(), t.tolist()
        bones.append(eb)
    for eb, p in zip(bones, parents, strict=True):
        if p >= 0:
            eb.parent = bones[p]
    bpy.ops.object.mode_set(mode="OBJECT")

    bpy.ops.object.select_all(action="DESELECT")
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    bpy.ops.mesh.select_all(action="SELECT")
    bpy.ops.mesh.separate(type="LOOSE")
    bpy.ops.object.mode_set(mode="OBJECT")
    parts = [o for o in scene.objects if o.type == "MESH"]

    bpy.ops.object.select_all(action="DESELECT")
    for o in parts:
        o.select_set(True)
    arm.select_set(True)
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.parent_set(type="ARMATURE_AUTO")

    weights = np.zeros((len(verts), len(names)), dtype=np.float64)
    for o in parts:
        index = np.zeros(len(o.data.vertices), dtype=np.int32)
        o.data.attributes["original_index"].data.foreach_get("value", index)
        column = {g.index: names.index(g.name) for g in o.vertex_groups if g.name in names}
        for v in o.data.vertices:
            for g in v.groups:
                if g.group in column:
                    weights[index[v.index], column[g.group]] += g.weight
    np.savez(dst, weights=weights)


if __name__ == "__main__":
    argv = sys.argv[sys.argv.index("--") + 1 :]
    main(argv[0], argv[1])
