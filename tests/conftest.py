"""Shared fixtures: Zenoh sessions on free loopback ports with multicast scouting off."""

from __future__ import annotations

import os
import re
import time
from pathlib import Path

import pytest

from softtwin.bus.ports import free_port
from softtwin.bus.session import BusConfig, open_session

pytest_plugins = ["pytester"]

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"

# Skips that CI must never have: each names a dependency that `.ci/run` installs. Under CI=true such a
# skip is reported as a failure, so a missing tool turns CI red instead of silently shrinking the suite.
# Skips that depend on the host (no root for namespaces or tmpfs, no /dev/cpu_dma_latency access, a C
# library without malloc_trim, the shared data set beside the clone) stay skips.
CI_REQUIRED_SKIP = re.compile(
    r"rerun|mosquitto|openssl|chromium|playwright|mcs|mono|faketime|torch|matplotlib|gltf-validator|node\b",
    re.IGNORECASE)


def _ci_strict() -> bool:
    return os.environ.get("CI", "").lower() in {"1", "true", "yes"}


def _skip_reason(report) -> str:
    longrepr = report.longrepr
    return longrepr[2] if isinstance(longrepr, tuple) and len(longrepr) == 3 else str(longrepr)


def _fail_required_skip(report) -> None:
    if not (_ci_strict() and report.skipped and not hasattr(report, "wasxfail")):
        return
    reason = _skip_reason(report)
    if CI_REQUIRED_SKIP.search(reason):
        report.outcome = "failed"
        report.longrepr = f"CI=true forbids this skip (a dependency .ci/run must install is missing): {reason}"


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    _fail_required_skip(outcome.get_result())


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector):
    outcome = yield
    _fail_required_skip(outcome.get_result())


@pytest.fixture
def zenoh_pair():
    """Two sessions in this process joined over loopback TCP: (listener, connector, endpoint)."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    a = open_session(BusConfig(listen=(endpoint,), multicast=False))
    b = open_session(BusConfig(connect=(endpoint,), listen=(), multicast=False))
    time.sleep(0.3)
    yield a, b, endpoint
    b.close()
    a.close()


@pytest.fixture
def registry():
    from softtwin.msgs import SchemaRegistry
    return SchemaRegistry.default()


@pytest.fixture(scope="session")
def quick_model(tmp_path_factory):
    """A briefly trained bellows-finger model, for the benches (their figures do not depend on its accuracy)."""
    from softtwin.model.calibrate import CalibrationConfig, calibrate, write_model
    from softtwin.profiles import load_profile
    from softtwin.sim.dataset import make_calibration_dataset

    profile = load_profile("bellows-finger")
    result = calibrate(make_calibration_dataset(profile, n=120, seed=0), CalibrationConfig(restarts=1, epochs=40))
    path, _ = write_model(result, tmp_path_factory.mktemp("bench-model") / "quick.onnx")
    return path
