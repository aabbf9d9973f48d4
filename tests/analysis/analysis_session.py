"""A station session for the analysis tests: F1's firmware in simulated time, real camera fits.

The emulated board (`softtwin.station.firmware.StationFirmware`: 1 kHz loop, Tustin filters, PI,
the plant with hysteresis) follows a staircase up to 1.5 bar and back; every 100 ms one stamp
gets a `sensors/raw` frame (the board's sample), a `camera/radius` from a rendered 640x360 frame of
the true curvature through the radius stage core, and the `truth/radius`. The plant's own glitches
are off; outliers are injected at known sample numbers instead, so a test knows where they are.
Written through the recorder's SessionWriter.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from softtwin import keys
from softtwin.msgs import SchemaRegistry, header
from softtwin.record.writer import Received, SessionWriter, WriterConfig

ROBOT = "flex1"
T0_NS = 1_790_000_000_000_000_000
CHANNELS = ["board_time", "pressure", "strain", "valve_duty", "reference"]
UNITS = ["s", "bar", "V", "1", "bar"]
PERIOD_NS = 100_000_000


@dataclass
class Injected:
    pressure: dict[int, float]
    strain: dict[int, float]
    curvature: dict[int, float]
    """sample number -> the value written instead of the true one."""


def small_camera():
    from softtwin.curvature.render import HD_CAMERA, FlexCamera, FlexCameraConfig

    cam = replace(HD_CAMERA, width=640, height=360, fx=729.6, fy=728.3, cx=317.2, cy=182.2)
    return FlexCamera(FlexCameraConfig(camera=cam), seed=4)


def simulate(levels_bar=(0.0, 0.3, 0.6, 0.9, 1.2, 1.5, 1.2, 0.9, 0.6, 0.3, 0.0), hold_s: float = 6.0,
             inject: bool = True, seed: int = 3):
    """(sensor messages, camera radius messages, truth messages, Injected)."""
    from softtwin.curvature.stage import CurvatureCore
    from softtwin.sim.camera import encode_jpeg
    from softtwin.station.firmware import FirmwareConfig, StationFirmware
    from softtwin.station.plant import PlantConfig

    plant = PlantConfig(pressure_glitch_per_s=0.0, strain_glitch_per_s=0.0, seed=seed)
    fw = StationFirmware(FirmwareConfig(plant=plant))
    cam = small_camera()
    core = CurvatureCore(camera_model=cam.camera_model)
    n = int(round(len(levels_bar) * hold_s * 10))
    rng = np.random.default_rng(seed)
    inj = Injected({}, {}, {})
    if inject:
        picks = rng.choice(np.arange(20, n - 20), size=30, replace=False)
        for j, i in enumerate(sorted(picks)):
            [inj.pressure, inj.strain, inj.curvature][j % 3][int(i)] = 0.0
    sensors, radii, truths = [], [], []
    for i in range(n):
        fw.set_reference(levels_bar[min(int(i / (hold_s * 10)), len(levels_bar) - 1)])
        fw.run_for(0.1)
        s, truth = fw.sample(), fw.truth()
        t_ns = T0_NS + i * PERIOD_NS
        p, strain = s.pressure_bar, s.strain_v
        if i in inj.pressure:
            p = inj.pressure[i] = p + float(rng.choice([-1, 1])) * float(rng.uniform(0.5, 1.2))
        if i in inj.strain:
            strain = inj.strain[i] = strain + float(rng.choice([-1, 1])) * float(rng.uniform(0.2, 0.6))
        sensors.append({"header": header(t_ns, "station"), "source": "station:emulated", "sample_index": s.counter,
                        "channel_names": CHANNELS, "units": UNITS,
                        "values": np.array([s.board_time_s, p, strain, s.valve_duty, s.reference_bar])})
        k = truth.curvature_per_mm
        frame = {"header": header(t_ns, "camera"), "format": "jpeg", "data": encode_jpeg(cam.render(k, 100.0), 85)}
        measured = core.step(frame)
        if i in inj.curvature:
            step = float(rng.uniform(0.004, 0.012))
            bad = k - step if k - step > 0 and rng.random() < 0.5 else k + step
            measured = dict(measured, status=0, curvature_per_mm=bad, radius_mm=1.0 / bad)
            inj.curvature[i] = bad
        radii.append(measured)
        truths.append({"header": header(t_ns, "sim"), "source": "sim", "status": 0 if k > 0 else 2,
                       "radius_mm": 1.0 / k if k > 0 else 0.0, "curvature_per_mm": k if k > 0 else 0.0,
                       "residual_mm": 0.0, "point_count": 0, "centre_px": np.zeros(0)})
    return sensors, radii, truths, inj


def write_session(path: Path, streams: dict[str, list[dict]], robot: str = ROBOT, images: int = 0) -> Path:
    """Messages (stream -> list) into one MCAP through the recorder's SessionWriter; `images` small
    camera/image frames too (the analysis must skip them)."""
    reg = SchemaRegistry.default()
    writer = SessionWriter(WriterConfig(output=path, fsync=False), reg, "sid-analysis",
                           {"profile": "flex-finger", "robot": robot})
    items = []
    for order, (stream, msgs) in enumerate(streams.items()):
        for m in msgs:
            t_ns = m["header"]["stamp"]["sec"] * 1_000_000_000 + m["header"]["stamp"]["nanosec"]
            items.append((t_ns, order, stream, m))
    for i in range(images):
        items.append((T0_NS + i * PERIOD_NS, 99, "camera/image",
                      {"header": header(T0_NS + i * PERIOD_NS, "camera"), "format": "jpeg", "data": b"\xff\xd8junk"}))
    items.sort(key=lambda it: it[:2])
    for t_ns, order, stream, m in items:
        type_name = keys.stream(stream).type_name
        writer.write(Received(t_ns + 1000 * (order + 1), keys.data_key(robot, stream), reg.encode(type_name, m),
                              reg.zenoh_encoding(type_name), None, t_ns))
    writer.finish({})
    return path
