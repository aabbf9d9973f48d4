"""The access policy of a softtwin deployment: who may publish and subscribe to what.

Here, not in bus/, because it is built from the pipeline's stage table (each stage reads its input
streams and publishes its outputs); bus/security.py knows roles and policies, not stages.
"""

from __future__ import annotations

from softtwin import keys
from softtwin.bus.security import ANY_ROBOT, Policy, Role, role_identities, stage_role, stream_pattern
from softtwin.rigs import VIZ_SPEC
from softtwin.rigs.bellows import BELLOWS_STAGES


def softtwin_policy(robot: str = ANY_ROBOT, mtls: bool = False) -> Policy:
    """The deployment of docs/distributed.md: the robot host publishes sensor streams, each stage its own
    streams, the gateway reads armatures only, the recorder reads everything."""
    roles = [
        Role("robot", publish=(stream_pattern("sensors/**", robot), stream_pattern("camera/**", robot),
                               stream_pattern("truth/**", robot), stream_pattern("diag/source", robot)),
             **role_identities("robot", mtls)),
        Role("recorder", subscribe=(keys.ALL_DATA,), publish=(keys.status_key("recorder"),),
             serve=(f"{keys.ROOT}/@ctl/recorder/**",), **role_identities("recorder", mtls)),
        Role("gateway", subscribe=(stream_pattern("armature", robot), stream_pattern("diag/gateway", robot)),
             publish=(stream_pattern("diag/gateway", robot),), **role_identities("gateway", mtls)),
    ]
    for name, spec in {**BELLOWS_STAGES, "viz": VIZ_SPEC}.items():
        latched = ("mesh/topology",) if name == "skin" else ()
        roles.append(stage_role(name, (spec.input_stream, *spec.side_inputs), spec.output_streams, latched, robot,
                                mtls))
    return Policy(tuple(roles))
