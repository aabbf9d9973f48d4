"""Ground truth from footage: red marker extraction from camera frames."""

from softtwin.footage.markers import MarkerConfig, MarkerDetection, MarkerTracker, extract_markers

__all__ = ["MarkerConfig", "MarkerDetection", "MarkerTracker", "extract_markers"]
