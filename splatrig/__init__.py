"""splatrig: rig and animate humanoid Gaussian-splat characters and meshes."""

from .errors import SplatrigError
from .gaussians import Gaussians, load_ply, save_ply
from .mesh import Mesh, load_input, load_mesh
from .rigfile import Rig, load_rig, save_rig

__all__ = [
    "Gaussians",
    "Mesh",
    "Rig",
    "SplatrigError",
    "load_input",
    "load_mesh",
    "load_ply",
    "load_rig",
    "rig",
    "save_ply",
    "save_rig",
]


def __getattr__(name: str):
    # splatrig.rig pulls in the network (torch) only when first used.
    if name == "rig":
        from .model.infer import rig

        return rig
    raise AttributeError(f"module 'splatrig' has no attribute {name!r}")
