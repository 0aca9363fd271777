"""The benchmark's ground truth must be right, and the benchmark must run."""
import json

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from robotapp.flow import bench  # noqa: E402


def _sample(img, x, y):
    return cv2.remap(img.astype(np.float32), x.astype(np.float32), y.astype(np.float32),
                     cv2.INTER_CUBIC)


def test_sequences_ground_truth_maps_frame0_onto_frame1():
    seqs = bench.make_sequences(["small"], noise_grey=0.0, size_table={"small": (90, 120)})
    assert {s.name for s in seqs} == {"translate-0.4", "translate-2.1", "large-7.3", "zoom", "rotate"}
    y, x = np.mgrid[12:78, 12:108].astype(np.float64)
    good = {}
    for s in seqs:
        u, v = s.truth(x, y)
        good[s.name] = np.abs(_sample(s.curr, x + u, y + v) - s.prev[12:78, 12:108]).mean()
        wrong = np.abs(_sample(s.curr, x - u, y - v) - s.prev[12:78, 12:108]).mean()
        assert wrong > 5 * good[s.name], s.name
    # Translations are exact by construction (Fourier shift), so their residual is only
    # the bicubic resampling of this check; zoom and rotation must do no worse.
    floor = max(good["translate-0.4"], good["translate-2.1"], good["large-7.3"])
    assert floor < 1.5
    assert good["zoom"] < 1.2 * floor and good["rotate"] < 1.2 * floor


def test_zoom_and_rotation_magnitudes_match_the_issue():
    # two sizes in one call: each sequence keeps its own centre and scale
    table = {"a": (90, 120), "b": (60, 200)}
    seqs = bench.make_sequences(["a", "b"], noise_grey=0.0, size_table=table)
    for s in seqs:
        h, w = table[s.size]
        if s.name == "zoom":
            u, _ = s.truth(np.array([0.0, w - 1.0]), np.array([(h - 1) / 2] * 2))
            assert np.allclose(np.abs(u), 1.9, atol=0.02)  # 1.9 px/frame at left/right edges
            _, v = s.truth(np.array([(w - 1) / 2] * 2), np.array([0.0, h - 1.0]))
            assert np.all(np.abs(v) <= 1.9)
        if s.name == "rotate":
            u, v = s.truth(np.array([0.0, w - 1.0]), np.array([0.0, h - 1.0]))
            assert np.allclose(np.hypot(u, v), 2.0, atol=0.02)  # 2 px/frame at the corners


def test_bench_main_runs_and_writes_json(tmp_path, capsys):
    pytest.importorskip("robotapp.flow._flowcore")
    out = tmp_path / "flow.json"
    assert bench.main(["--sizes", "qvga", "--repeats", "1", "--no-reference", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    methods = {r["method"] for r in data["rows"]}
    assert {"core C", "full search R=3", "DIS ultrafast", "DIS fast", "Farneback",
            "pyramidal LK"} <= methods
    assert "targets (default core" in capsys.readouterr().out
