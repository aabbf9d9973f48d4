"""The MQTT gateway: live armature poses for headsets (Unity on a HoloLens, WebXR), see viewers/PROTOCOL.md."""
