"""What every motion source shares: named joints sampled at a fixed frame time.

:class:`~splatrig.bvh.Motion` (BVH files) and :class:`~splatrig.gltf_motion.NodeMotion`
(glTF node animations) both derive from :class:`NamedJoints`, which needs their ``names``
(list of str), ``frame_time`` (seconds) and ``path`` (for error messages).
"""

from __future__ import annotations

from .errors import SplatrigError


class NamedJoints:
    """Joint lookup and frame rate over ``self.names``, ``self.frame_time`` and ``self.path``."""

    names: list[str]
    frame_time: float
    path: str

    @property
    def num_joints(self) -> int:
        return len(self.names)

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    def index(self, name: str) -> int:
        """Index of joint ``name``; SplatrigError (naming the file) if absent."""
        try:
            return self.names.index(name)
        except ValueError:
            raise SplatrigError(f"no joint named {name!r}", self.path or None) from None
