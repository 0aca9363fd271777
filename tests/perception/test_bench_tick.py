"""`robotapp bench tick` reports every stage of a tick, the moving-object detector and ground
speed included (its figures are benchmarks: only their presence and sense are checked)."""
from __future__ import annotations

import math

import pytest

from robotapp.perception import bench_tick


def test_every_stage_is_timed_and_the_detector_ran():
    r = bench_tick.run_one("seed", 320, 240, 12)
    if r is None:
        pytest.skip("flow core not installed")
    for stage in bench_tick.STAGES:
        assert math.isfinite(r[stage]) and r[stage] >= 0, stage
    assert r["vectors"] > 20
    # the detector runs on every run_every-th frame (every frame by default) of the 9 after warm-up
    assert r["moving_runs"] >= 3


def test_main_prints_a_row_per_method_and_size(capsys):
    assert bench_tick.main(["--frames", "6", "--methods", "seed"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert "moving" in out[0] and "ground" in out[0] and "cpu" in out[0]
    rows = [line for line in out[1:] if line.startswith("seed")]
    assert len(rows) == 2 and "320x240" in rows[0] and "640x480" in rows[1]


def test_the_short_field_gets_its_own_row_and_is_timed(capsys):
    assert bench_tick.main(["--frames", "6", "--methods", "seed", "--seed-short-gap-px", "16"]) == 0
    out = capsys.readouterr().out.splitlines()
    col = out[0].split().index("short")
    rows = {(r[0], r[1]): float(r[col]) for r in (line.split() for line in out[1:])}
    assert set(rows) == {(m, s) for m in ("seed", "seed+1f") for s in ("320x240", "640x480")}
    # the one-frame field's depth stage ran in its rows only
    assert all((t > 0) == (m == "seed+1f") for (m, _), t in rows.items()), rows
