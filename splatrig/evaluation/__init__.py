"""Evaluation of rigs on real rigged characters (``splatrig eval``).

Modules: :mod:`.gltf_skin` (skinned glTF/GLB/VRM loader), :mod:`.bone_map` (naming
schemes and manual maps -> Mixamo-52), :mod:`.cases` (ground-truth test cases),
:mod:`.metrics` (METRICS.md definitions), :mod:`.skinning` (dense LBS and the fixed
motion), :mod:`.scoring` (all metrics for one prediction), :mod:`.baselines` (nearest
bone, libigl harmonic, Blender automatic weights, our bone heat), :mod:`.harness` (tables).
"""

#: Methods a table can score, in column order (here so the CLI lists them without scipy).
METHODS = ("ours", "nearest", "harmonic", "blender", "heat", "truth")
