"""The procedural rig of any built-in robot kind: the bellows mesh or the single-chamber finger."""

from __future__ import annotations

from softtwin.skin.rig import Rig


def profile_rig(profile, vertices: int | None = None) -> Rig:
    """The rig the skin stage, the recorder's attachment and the gateway's glb use for ``profile``."""
    if getattr(profile, "is_constant_curvature", False):
        from softtwin.skin.flex_mesh import flex_rig
        return flex_rig(profile, vertices)
    from softtwin.skin.mesh import bellows_rig
    return bellows_rig(profile, vertices)
