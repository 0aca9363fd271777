"""Shared helpers. Tests that need espeak-ng fail (not skip) on CI when it is missing:
scripts/test installs it, so its absence there is a broken setup, not an optional feature."""
from __future__ import annotations

import os
import shutil

import pytest


def require(program: str) -> None:
    if shutil.which(program) is None:
        if os.environ.get("CI"):
            pytest.fail(f"{program} is not installed; scripts/test installs it (need_deb)")
        pytest.skip(f"{program} is not installed (scripts/test installs it)")


@pytest.fixture
def espeak():
    require("espeak-ng")
    pytest.importorskip("pocketsphinx")
