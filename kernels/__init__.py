"""Warp kernels (installed as ``splatrig.kernels``)."""
