"""The virtual bellows rig: the virtual actuator behind the two 2018 boards, each on its own pty.

A calibration session talks to it exactly as to the real rig: the sensor board answers ``a``
with 4 ``R,G,B,C`` lines, the actuator board takes ``P<pressure>`` and ``A<angle>``
(:class:`~softtwin.acquisition.emulator.BoardEmulator` plays both). Behind them one
:class:`~softtwin.sim.actuator.VirtualActuator` is advanced to the instant of every sensor
request, so the counts, the truth and the camera frame of a sample are of the same state.

How the board's set points move the virtual actuator (the 2018 firmware's units are not
documented, so this is the rig's stated convention, :class:`VirtualRigConfig`):

- ``P``: 55-90 maps linearly onto 0 .. ``max_pressure_kpa`` (55 vents the chamber);
- ``A``: the obstacle servo swings a rod of ``rod_radius_mm`` on an arm of ``arm_mm`` about a
  pivot on the bending side; the arm points at ``arm_start_deg + A`` in the base frame. With the
  defaults, angles below about 25 and above about 95 park the rod out of reach; in between it
  meets the bending actuator at a pressure that depends on the angle. The rod never touches the
  straight actuator.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np

from softtwin.acquisition.actuator_board import PRESSURE_RANGE
from softtwin.acquisition.board_protocol import BoardProtocol
from softtwin.acquisition.emulator import BoardEmulator
from softtwin.errors import ConfigError
from softtwin.sim.actuator import VirtualActuator
from softtwin.sim.kinematics import Obstacle


@dataclass(frozen=True)
class VirtualRigConfig:
    pivot_mm: tuple[float, float] = (75.0, 75.0)
    arm_mm: float = 50.0
    arm_start_deg: float = -150.0
    rod_radius_mm: float = 4.0

    def __post_init__(self) -> None:
        if not (self.arm_mm > 0 and self.rod_radius_mm > 0):
            raise ConfigError("arm_mm and rod_radius_mm must be positive")


def pressure_kpa_for(setpoint: int, max_pressure_kpa: float) -> float:
    """The board's ``P`` units -> the chamber set point in kPa (see the module docstring)."""
    lo, hi = PRESSURE_RANGE
    return max_pressure_kpa * (min(max(setpoint, lo), hi) - lo) / (hi - lo)


def rod_centre_mm(angle_deg: float, config: VirtualRigConfig) -> tuple[float, float]:
    phi = math.radians(config.arm_start_deg + angle_deg)
    return (config.pivot_mm[0] + config.arm_mm * math.cos(phi), config.pivot_mm[1] + config.arm_mm * math.sin(phi))


class VirtualBellowsRig:
    """Two emulated boards on ptys (:attr:`sensor_port`, :attr:`actuator_port`) over one virtual actuator."""

    def __init__(self, profile, seed: int = 0, config: VirtualRigConfig | None = None) -> None:
        self.profile = profile
        self.config = config or VirtualRigConfig()
        self.actuator = VirtualActuator(profile, seed=seed)
        self._lock = threading.Lock()
        self._pressure_kpa = 0.0
        self._t_last: float | None = None
        self.last_sample = None
        self.sensor_board = BoardEmulator.from_profile(profile, counts=self._counts, seed=seed).start()
        try:
            self.actuator_board = BoardEmulator(BoardProtocol.from_profile(profile), actuator=True,
                                                on_setpoint=self._on_setpoint, seed=seed).start()
        except BaseException:
            self.sensor_board.stop()
            raise

    @property
    def sensor_port(self) -> str:
        return self.sensor_board.path

    @property
    def actuator_port(self) -> str:
        return self.actuator_board.path

    def _on_setpoint(self, kind: str, value: int) -> None:
        with self._lock:
            if kind == "P":
                self._pressure_kpa = pressure_kpa_for(value, self.profile.actuator.max_pressure_kpa)
            else:
                centre = rod_centre_mm(value, self.config)
                self.actuator.set_obstacle(Obstacle("point", centre, radius_mm=self.config.rod_radius_mm))

    def _counts(self, t_s: float) -> np.ndarray:
        """The sensor board's counts source: advance the actuator to this request's instant."""
        with self._lock:
            dt = 0.0 if self._t_last is None else max(0.0, t_s - self._t_last)
            self._t_last = t_s
            sample = self.actuator.step(dt, self._pressure_kpa)
            self.last_sample = sample
            return sample.counts

    def take_sample(self):
        """The virtual actuator's state at the last sensor request (its truth and its picture)."""
        with self._lock:
            return self.last_sample

    def close(self) -> None:
        for board in (self.sensor_board, self.actuator_board):
            board.stop()
