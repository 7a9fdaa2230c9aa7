"""vpp4dc: depth completion as virtual stereo (VPP4DC, Bartolomei et al., 3DV 2024)."""

from __future__ import annotations

from .hookspecs import hookimpl

__version__ = "0.1.0"

__all__ = ["hookimpl", "__version__"]
