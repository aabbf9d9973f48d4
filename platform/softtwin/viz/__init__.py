"""The viz stage: the twin in ROS 2's standard visualisation types (MarkerArray, TFMessage), so
Foxglove's and RViz's 3D panels draw it from a recording or live (see `softtwin.viz.core`)."""
