"""Radius of curvature of the flex finger from camera frames: virtual frames, extraction, stage core."""
