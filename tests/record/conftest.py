"""Fixtures for the recorder and replay tests."""
from __future__ import annotations

import pytest

from tests.record.record_helpers import eventful_app
from robotapp.record import RecordOptions, attach


@pytest.fixture(scope="module")
def recorded_walk(tmp_path_factory):
    """A 180-tick eventful walk recorded once per module; returns (path, app, hal)."""
    app, hal = eventful_app()
    path = tmp_path_factory.mktemp("walk") / "walk.mcap"
    attach(app, path, RecordOptions(chunk_bytes=64 * 1024))
    app.frames_seen = {}
    app.after_tick.append(lambda robot: app.frames_seen.setdefault(robot.last_snapshot.frame.seq,
                                                                   robot.last_snapshot.frame.gray.copy()))
    app.run(180, close_hal=False)
    return path, app, hal
