"""The skin stage: a rigged mesh of the robot and linear blend skinning of it.

``bellows_rig(profile)`` builds the procedural rig, ``LinearBlendSkinning(rig).deform(pose)`` (alias
``SkinCore``) deforms it, ``export_glb`` / ``import_glb`` move rigs in and out as glTF 2.0 binaries.
"""

from softtwin.skin.gltf import GltfError, export_glb, import_glb, rig_from_glb_bytes, rig_to_glb_bytes
from softtwin.skin.lbs import LinearBlendSkinning, SkinCore, blas_threads, set_blas_threads
from softtwin.skin.mesh import bellows_mesh, bellows_rig, ramp_weights
from softtwin.skin.rig import MAX_INFLUENCES, Rig, RigError, normalize_influences

__all__ = ["GltfError", "LinearBlendSkinning", "MAX_INFLUENCES", "Rig", "RigError", "SkinCore", "bellows_mesh",
           "bellows_rig", "blas_threads", "export_glb", "import_glb", "normalize_influences", "ramp_weights",
           "rig_from_glb_bytes", "rig_to_glb_bytes", "set_blas_threads"]
