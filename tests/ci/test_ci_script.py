"""`.ci/system-packages` fails loudly under CI=true when a package the tests need cannot be installed."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / ".ci" / "system-packages"
BOGUS = "softtwin-no-such-package-zz9"


def _run(ci: str) -> subprocess.CompletedProcess:
    env = {"PATH": os.environ.get("PATH", "/usr/sbin:/usr/bin:/sbin:/bin"), "CI": ci, "CI_APT_PACKAGES": BOGUS}
    return subprocess.run(["bash", str(SCRIPT)], capture_output=True, text=True, env=env, timeout=240)


@pytest.mark.skipif(shutil.which("dpkg-query") is None, reason="not a Debian machine: the script targets apt")
def test_a_package_that_cannot_be_installed_fails_under_ci():
    done = _run("true")
    assert done.returncode != 0
    assert "FAILED" in done.stderr and BOGUS in done.stderr


@pytest.mark.skipif(shutil.which("dpkg-query") is None, reason="not a Debian machine: the script targets apt")
def test_outside_ci_the_same_failure_is_a_warning():
    done = _run("")
    assert done.returncode == 0
    assert "warning" in done.stderr and BOGUS in done.stderr


def test_installed_packages_are_not_reinstalled():
    if shutil.which("dpkg-query") is None:
        pytest.skip("not a Debian machine")
    env = {"PATH": os.environ.get("PATH", "/usr/sbin:/usr/bin:/sbin:/bin"), "CI": "true", "CI_APT_PACKAGES": "bash"}
    done = subprocess.run(["bash", str(SCRIPT)], capture_output=True, text=True, env=env, timeout=60)
    assert done.returncode == 0 and done.stderr == ""


CONFTEST_CHECK = '''
import pytest

def test_needs_broker():
    pytest.skip("mosquitto is not installed")

def test_needs_root():
    pytest.skip("no network namespaces: needs root")
'''


def test_conftest_turns_a_required_skip_into_a_failure_under_ci(pytester, monkeypatch):
    pytester.makeconftest((Path(__file__).resolve().parents[1] / "conftest.py").read_text())
    pytester.makepyfile(test_probe=CONFTEST_CHECK)
    monkeypatch.setenv("CI", "true")
    pytester.runpytest("-p", "no:cacheprovider").assert_outcomes(failed=1, skipped=1)
    monkeypatch.setenv("CI", "")
    pytester.runpytest("-p", "no:cacheprovider").assert_outcomes(skipped=2)
