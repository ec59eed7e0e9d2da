"""Run inside Blender: import a GLB and dump its armature and skin weights as JSON.

Usage: blender -b --factory-startup --python blender_dump_glb.py -- IN.glb OUT.json
Positions are converted back from Blender's Z-up to glTF's Y-up: (x, y, z)_gltf =
(x, z, -y)_blender.
"""

import json
import sys

import bpy
import numpy

# Debian's Blender 3.4 glTF importer still uses ``np.bool``, removed in numpy 1.24.
if not hasattr(numpy, "bool"):
    numpy.bool = bool

src, dst = sys.argv[sys.argv.index("--") + 1 :][:2]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=src)


def to_gltf(v):
    return [v[0], v[2], -v[1]]


armatures = [o for o in bpy.data.objects if o.type == "ARMATURE"]
meshes = [o for o in bpy.data.objects if o.type == "MESH"]
arm = armatures[0]
bones = {b.name: to_gltf(arm.matrix_world @ b.head_local) for b in arm.data.bones}
mesh = meshes[0]
names = [g.name for g in mesh.vertex_groups]
positions = [to_gltf(mesh.matrix_world @ v.co) for v in mesh.data.vertices]
weights = [{names[g.group]: g.weight for g in v.groups if g.weight > 0} for v in mesh.data.vertices]
actions = [a.name for a in bpy.data.actions]
# Posed joint heads at the first and the last key of the imported animation.
posed = []
if arm.animation_data and arm.animation_data.action:
    start, end = arm.animation_data.action.frame_range
    for frame in (start, end):
        whole = int(frame)
        bpy.context.scene.frame_set(whole, subframe=frame - whole)
        posed.append({p.name: to_gltf(arm.matrix_world @ p.head) for p in arm.pose.bones})
with open(dst, "w") as f:
    json.dump(
        {
            "armatures": len(armatures),
            "bones": bones,
            "parents": {b.name: b.parent.name if b.parent else None for b in arm.data.bones},
            "positions": positions,
            "weights": weights,
            "actions": actions,
            "posed": posed,
        },
        f,
    )
