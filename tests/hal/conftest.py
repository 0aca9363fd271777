"""Contract-test plumbing for tests/hal.

Backends under test are the rigs in tests/hal/rigs.py (mock backends, and each real backend
on its emulation). HOOK for more backends (the sim): add tests/hal/rigs_<name>.py that
registers factories with `@rig("gyro", "sim")` etc.; every rigs_*.py here is imported, and
each contract test that asks for a `<kind>_rig` fixture runs once per registered backend.

Hardware tests are marked `@pytest.mark.hardware` and run only when ROBOTAPP_HARDWARE=1.
"""
from __future__ import annotations

import importlib
import os
import pathlib
import sys

import pytest

sys.path.insert(0, str(pathlib.Path(__file__).parent))
import rigs  # noqa: E402

for _path in sorted(pathlib.Path(__file__).parent.glob("rigs_*.py")):
    importlib.import_module(_path.stem)


def pytest_generate_tests(metafunc):
    for kind in rigs.RIGS:
        name = f"{kind}_rig"
        if name in metafunc.fixturenames:
            metafunc.parametrize(name, sorted(rigs.RIGS[kind]), indirect=True)


def _make(kind):
    @pytest.fixture
    def fixture(request):
        r = rigs.RIGS[kind][request.param](request)
        yield r
        r.close()
    return fixture


for _kind in rigs.RIGS:
    globals()[f"{_kind}_rig"] = _make(_kind)


def pytest_collection_modifyitems(config, items):
    if os.environ.get("ROBOTAPP_HARDWARE") == "1":
        return
    skip = pytest.mark.skip(reason="needs real hardware; set ROBOTAPP_HARDWARE=1 to run")
    for item in items:
        if "hardware" in item.keywords:
            item.add_marker(skip)
