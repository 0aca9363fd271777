"""The recording's files: a killed writer leaves a readable file; rotation bounds the size."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from mcap.reader import make_reader

from hal.replay.reader import load, segment_files
from robotapp.cli import main
from robotapp.record import RecordOptions, attach

from tests.record.record_helpers import eventful_app

ROOT = Path(__file__).resolve().parents[2]
KiB = 1024


def test_a_killed_recorder_leaves_a_file_readable_up_to_its_last_chunk(tmp_path, capsys):
    path = tmp_path / "walk.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "robotapp", "--log-level", "WARNING", "run",
                             "--board", str(ROOT / "boards/mock.toml"), "--record", str(path)],
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 60          # a wait for data, not a timing check
        while time.monotonic() < deadline and (not path.exists() or path.stat().st_size < 2_000_000):   # several chunks of frames
            time.sleep(0.05)
        assert proc.poll() is None, proc.stderr.read().decode()
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    rec = load(path)
    assert not rec.clean                          # no end marker, no summary
    ticks = rec.tick_times()
    assert len(ticks) > 20
    with open(path, "rb") as f:                   # the index-based reader cannot: no footer
        try:
            make_reader(f).get_summary()
            has_summary = True
        except Exception:
            has_summary = False
    assert not has_summary
    capsys.readouterr()
    assert main(["replay", str(path), "--check"]) == 0
    out = capsys.readouterr().out
    assert "check: identical" in out and "cut short" in out


def _record(tmp_path, options, ticks=90):
    app, hal = eventful_app()
    path = tmp_path / "walk.mcap"
    rec = attach(app, path, options)
    app.run(ticks)
    return path, rec


def test_rotation_splits_into_segments_that_replay_as_one(tmp_path, capsys):
    path, rec = _record(tmp_path, RecordOptions(max_segment_bytes=300 * KiB, max_total_bytes=1 << 30,
                                                chunk_bytes=64 * KiB))
    files = segment_files(path)
    assert len(files) >= 3 and files[0] == path and files[1].name == "walk.001.mcap"
    for f in files:                               # each segment is a whole MCAP file on its own
        with open(f, "rb") as fh:
            s = make_reader(fh).get_summary()
            assert s.statistics.message_count > 0
    capsys.readouterr()
    assert main(["replay", str(files[-1]), "--check"]) == 0
    assert "check: identical" in capsys.readouterr().out


def test_rotation_deletes_the_oldest_segments_beyond_the_budget(tmp_path, capsys):
    budget = 600 * KiB
    path, rec = _record(tmp_path, RecordOptions(max_segment_bytes=200 * KiB, max_total_bytes=budget,
                                                chunk_bytes=64 * KiB))
    files = segment_files(tmp_path / "walk.002.mcap")
    assert len(rec.writer.segments) > len(files)               # some were deleted
    assert not path.exists()                                   # the oldest first
    assert sum(f.stat().st_size for f in files) <= budget
    replay = load(files[0])
    assert replay.first_segment > 0 and not replay.complete
    # What is left still opens and replays (each segment restates the devices) ...
    capsys.readouterr()
    assert main(["replay", str(files[0])]) == 0
    # ... but it cannot be checked: the robot's state at the cut is not in the files.
    assert main(["replay", str(files[0]), "--check"]) == 1
    assert "rotation deleted" in capsys.readouterr().err


def test_directory_mode_names_each_walk(tmp_path):
    app, hal = eventful_app()
    rec = attach(app, str(tmp_path / "recordings") + "/")
    app.run(10)
    files = list((tmp_path / "recordings").glob("walk-*.mcap"))
    assert files == [rec.path] and load(files[0]).clean
