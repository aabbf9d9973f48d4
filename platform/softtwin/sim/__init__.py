"""The virtual actuator: pure simulation cores (no bus, no I/O beyond the dataset writer and JPEG).

- `pressure`: commanded -> chamber pressure (first order) -> effective pressure (hysteresis)
- `kinematics`: bending with an inextensible layer, obstacle contact, markers and bone poses
  (model "rod", the default, or "arcs", the first simulator's one arc per bellow)
- `rod`: the layer as a continuous elastic rod (elements, stiffness, loads, penalty contact, Newton)
- `loads`: external forces (tip load, pinch, distributed push) and their random draw
- `layer`: the layer's closed-form geometry (a batch path in numpy, a one-sample path in scalar math)
- `colour_sensor`: RGBC counts from the local bending (cross-talk, shot noise, outliers)
- `sensor_effects`: silicone lag (hysteresis, creep), temperature drift, light leak, saturation, a dead sensor
- `profile_config`: `SimConfig` from a profile's `[sim]` table
- `accuracy`: baselines and the network scored on fresh configurations, unit A and unit B (docs/sim.md)
- `actuator`: `VirtualActuator`, `SimSample`, `CommandGenerator`, `SimConfig`
- `dataset`: `make_calibration_dataset`, `write_calibration_dataset`
- `camera`: `CameraRenderer` (checkerboard, strip, red markers, lens distortion), `encode_jpeg`
  (imports OpenCV; import it from `softtwin.sim.camera` directly)
"""

from softtwin.sim.actuator import Command, CommandConfig, CommandGenerator, SimConfig, SimSample, VirtualActuator
from softtwin.sim.colour_sensor import ColourSensorModel, SensorConfig
from softtwin.sim.dataset import make_calibration_dataset, write_calibration_dataset
from softtwin.sim.kinematics import BendConfig, Kinematics, Obstacle, ObstacleConfig, Shape
from softtwin.sim.pressure import PressureConfig, PressureModel

__all__ = [
    "BendConfig", "ColourSensorModel", "Command", "CommandConfig", "CommandGenerator", "Kinematics", "Obstacle",
    "ObstacleConfig", "PressureConfig", "PressureModel", "SensorConfig", "Shape", "SimConfig", "SimSample",
    "VirtualActuator", "make_calibration_dataset", "write_calibration_dataset",
]
