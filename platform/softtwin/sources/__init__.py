"""Live sources: the virtual actuator, the serial sensor board, cameras and the pressure station.

Each publishes on the robot's keys and stamps a sample with its acquisition time, which every later stage keeps.
"""
