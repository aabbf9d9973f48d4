"""Robot profiles: one TOML file per robot, the single source of its geometry and sensors."""

from softtwin.profiles.profile import ProfileError, RobotProfile, load_profile

__all__ = ["ProfileError", "RobotProfile", "load_profile"]
