"""Sessions of the emulated flex finger for the state-model tests, without the pty and the camera.

F1's pure plant (`softtwin.station.plant`) is run at 1 kHz under the PI controller of
`softtwin.station.filters`, tracking a pseudo-random reference; every 100 ms a `sensors/raw` frame
(the plant's measured pressure and strain) and a `camera/radius` (the true curvature with a little
measurement noise, STRAIGHT at zero, the occasional failed fit) are taken at one stamp, as a
session does. The full session over a pseudo-terminal with the rendered camera is the e2e test's.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from softtwin import keys
from softtwin.msgs import SchemaRegistry, header
from softtwin.record.writer import Received, SessionWriter, WriterConfig

ROBOT = "flex1"
T0_NS = 1_780_000_000_000_000_000
CHANNELS = ["board_time", "pressure", "strain", "valve_duty", "reference"]
UNITS = ["s", "bar", "V", "1", "bar"]


def simulate(seconds: float, seed: int = 0, rate_hz: float = 10.0, no_fit_fraction: float = 0.02):
    """(sensor messages, camera radius messages, truth messages) of a virtual session."""
    from softtwin.station.filters import PIController
    from softtwin.station.plant import Plant, PlantConfig

    plant = Plant(PlantConfig(seed=seed))
    pi = PIController()
    rng = np.random.default_rng(seed + 1000)
    dt = 1e-3
    per_sample = int(round(1.0 / (rate_hz * dt)))
    per_control = int(round(pi.config.period_s / dt))
    reference, hold_until, duty = 0.0, 0.0, 0.0
    sensors, radii, truths = [], [], []
    for i in range(int(seconds / dt)):
        t = i * dt
        if t >= hold_until:
            reference = float(rng.uniform(0.0, 2.0)) if rng.random() > 0.15 else 0.0
            hold_until = t + float(rng.uniform(1.5, 7.0))
        if i % per_control == 0:
            duty = pi.step(reference, plant.pressure_bar)
        state = plant.step(duty, dt)
        if i % per_sample == 0:
            t_ns = T0_NS + int(round(t * 1e9))
            p, s = plant.measure(1.0 / rate_hz)
            sensors.append({"header": header(t_ns, "station"), "source": "station:emulated", "sample_index": i,
                            "channel_names": CHANNELS, "units": UNITS,
                            "values": np.array([t, p, s, duty, reference], dtype=np.float64)})
            k = state.curvature_per_mm
            radii.append(curvature_msg(t_ns, "camera", k * (1 + 0.01 * rng.standard_normal()),
                                       no_fit=rng.random() < no_fit_fraction))
            truths.append(curvature_msg(t_ns, "sim", k))
    return sensors, radii, truths


def curvature_msg(t_ns: int, source: str, k: float, no_fit: bool = False) -> dict:
    if no_fit:
        status, r, k = 1, 0.0, 0.0
    elif k <= 0:
        status, r, k = 2, 0.0, 0.0
    else:
        status, r = 0, 1.0 / k
    return {"header": header(t_ns, "camera"), "source": source, "status": status, "radius_mm": r,
            "curvature_per_mm": k, "residual_mm": 0.0, "point_count": 0, "centre_px": np.zeros(0)}


def write_session(path: Path, sensors: list[dict], radii: list[dict], truths: list[dict] = (),
                  robot: str = ROBOT) -> Path:
    """The messages into an MCAP file through the recorder's SessionWriter."""
    reg = SchemaRegistry.default()
    writer = SessionWriter(WriterConfig(output=path, fsync=False), reg, "sid-statemodel",
                           {"profile": "flex-finger", "robot": robot})
    items = []
    for order, (stream, msgs) in enumerate((("sensors/raw", sensors), ("camera/radius", radii),
                                            ("truth/radius", truths))):
        for m in msgs:
            t_ns = m["header"]["stamp"]["sec"] * 1_000_000_000 + m["header"]["stamp"]["nanosec"]
            items.append((t_ns, order, stream, m))
    items.sort(key=lambda it: it[:2])
    for t_ns, order, stream, m in items:
        type_name = keys.stream(stream).type_name
        writer.write(Received(t_ns + 1000 * (order + 1), keys.data_key(robot, stream), reg.encode(type_name, m),
                              reg.zenoh_encoding(type_name), None, t_ns))
    writer.finish({})
    return path
