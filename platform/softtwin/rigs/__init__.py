"""Rig plug-ins: one per kind of robot, chosen once from the profile's `[actuator] kind`.

The runner, the CLI, reprocessing and the viewers ask the rig (`rig_for(profile)`) which stages a
robot has and how to build them; nothing outside this package branches on the kind of robot.
"""

from __future__ import annotations

from softtwin.bus.node import StageSpec
from softtwin.profiles import RobotProfile
from softtwin.rigs.base import Rig
from softtwin.rigs.bellows import BellowsRig
from softtwin.rigs.flex import FlexRig
from softtwin.skin.rig import Rig as MeshRig
from softtwin.viz import core as viz_core

RIGS: dict[str, Rig] = {rig.kind: rig for rig in (BellowsRig(), FlexRig())}
# Every rig has an armature, so every rig has the viz stage (MarkerArray and TF for Foxglove and RViz); it
# steps off the chain's thread.
VIZ_SPEC = StageSpec("viz", viz_core.DRIVER, viz_core.OUTPUTS, in_receive_thread=False,
                     side_inputs=viz_core.SIDE_INPUTS)
ALL_STAGE_NAMES: tuple[str, ...] = tuple(dict.fromkeys((*(n for rig in RIGS.values() for n in rig.stage_names),
                                                         VIZ_SPEC.name)))


def rig_for(profile: RobotProfile) -> Rig:
    """The plug-in of this profile's kind of robot."""
    kind = profile.actuator.kind
    if kind not in RIGS:
        raise ValueError(f"profile {profile.name}: no rig for actuator kind {kind!r}; rigs: {', '.join(RIGS)}")
    return RIGS[kind]


def mesh_rig(profile: RobotProfile, vertices: int | None = None) -> MeshRig:
    """The skinned mesh of ``profile`` (the skin stage's, the recorder's attachment, the gateway's glb)."""
    return rig_for(profile).mesh_rig(profile, vertices)
