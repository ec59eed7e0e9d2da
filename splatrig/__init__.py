"""splatrig: rig and animate humanoid Gaussian-splat characters and meshes."""

from .errors import SplatrigError
from .gaussians import Gaussians
from .rigfile import Rig, load_rig, save_rig

__all__ = ["Gaussians", "Rig", "SplatrigError", "load_rig", "save_rig"]
