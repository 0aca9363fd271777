"""`robotapp calibrate camera`: chessboard images rendered by a known camera (pinhole plus
lens distortion) give back its intrinsics, written into the board file's [camera] table
with the rest of the file untouched."""
from __future__ import annotations

import math
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

from robotapp.cli import main as cli_main
from robotapp.config import load_board

W, H = 640, 480
K_TRUE = np.array([[520.0, 0.0, 318.0], [0.0, 515.0, 243.0], [0.0, 0.0, 1.0]])
D_TRUE = np.array([-0.12, 0.05, 0.0, 0.0, 0.0])
COLS, ROWS, SQUARE = 9, 6, 0.025     # inner corners, metres


def _board_texture(px_per_square: int = 40) -> tuple[np.ndarray, float]:
    """A chessboard of (COLS+1) x (ROWS+1) squares with a white margin; texels per metre."""
    sq = px_per_square
    img = np.full(((ROWS + 1) * sq + 2 * sq, (COLS + 1) * sq + 2 * sq), 255, np.uint8)
    for r in range(ROWS + 1):
        for c in range(COLS + 1):
            if (r + c) % 2 == 0:
                img[sq + r * sq:sq + (r + 1) * sq, sq + c * sq:sq + (c + 1) * sq] = 0
    return img, sq / SQUARE


def _render(rvec, tvec, tex, tex_per_m) -> np.ndarray:
    """The board plane (z = 0, origin at the first inner corner) seen by K_TRUE with D_TRUE."""
    R, _ = cv2.Rodrigues(np.asarray(rvec, float))
    t = np.asarray(tvec, float).reshape(3)
    # plane metres -> texture px: the first inner corner sits one square plus the margin in
    T = np.array([[1 / tex_per_m, 0, -2 * SQUARE], [0, 1 / tex_per_m, -2 * SQUARE], [0, 0, 1.0]])
    Hm = K_TRUE @ np.column_stack([R[:, 0], R[:, 1], t]) @ T           # texture px -> ideal image px
    ideal = cv2.warpPerspective(tex, Hm, (W, H), flags=cv2.INTER_LINEAR, borderValue=128)
    # distort: each output (distorted) pixel samples the ideal image where its ray lands
    xs, ys = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    pts = np.stack([xs.ravel(), ys.ravel()], axis=1).reshape(-1, 1, 2)
    und = cv2.undistortPoints(pts, K_TRUE, D_TRUE, P=K_TRUE).reshape(H, W, 2).astype(np.float32)
    return cv2.remap(ideal, und[..., 0], und[..., 1], cv2.INTER_LINEAR, borderValue=128)


def _poses():
    rng = np.random.default_rng(3)
    out = []
    for k in range(16):
        rvec = np.array([rng.uniform(-0.45, 0.45), rng.uniform(-0.45, 0.45), rng.uniform(-0.2, 0.2)])
        R, _ = cv2.Rodrigues(rvec)
        centre = np.array([COLS - 1, ROWS - 1, 0.0]) * SQUARE / 2
        # the board's centre spread over the image, so the lens is seen out to the corners
        z = rng.uniform(0.35, 0.55)
        t = np.array([rng.uniform(-0.28, 0.28) * z, rng.uniform(-0.2, 0.2) * z, z]) - R @ centre
        out.append((rvec, t))
    return out


BOARD_TEXT = """# a robot build, with comments that must survive
name = "test-robot"

[loop]
rate_hz = 30

[clock]
driver = "virtual"

[camera]
driver = "mock"
width = 320          # the board runs the camera at QVGA
height = 240
fx = 100.0
mount_height_m = 0.5

[drive]
driver = "mock"

[gyro]
driver = "mock"

[haptic]
driver = "mock"

[cane]
driver = "mock"

[speech_out]
driver = "mock"

[speech_in]
driver = "mock"
"""


@pytest.fixture(scope="module")
def images(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("chessboard")
    tex, tpm = _board_texture()
    for i, (rvec, t) in enumerate(_poses()):
        cv2.imwrite(str(d / f"board_{i:02d}.png"), _render(rvec, t, tex, tpm))
    (d / "notes.txt").write_text("not an image")
    return d


def test_calibration_recovers_the_camera_and_keeps_the_board_file(images, tmp_path, capsys):
    board = tmp_path / "robot.toml"
    board.write_text(BOARD_TEXT)
    load_board(str(board))                                    # a valid board before
    assert cli_main(["calibrate", "camera", "--images", str(images), "--board", str(board), "--pattern", "9x6"]) == 0
    text = board.read_text()
    cam = tomllib.loads(text)["camera"]
    # the images are VGA, the board runs QVGA: the intrinsics are scaled by one half
    s = 0.5
    assert math.isclose(cam["fx"], K_TRUE[0, 0] * s, rel_tol=0.01)
    assert math.isclose(cam["fy"], K_TRUE[1, 1] * s, rel_tol=0.01)
    assert abs(cam["cx"] - ((K_TRUE[0, 2] + 0.5) * s - 0.5)) < 1.5
    assert abs(cam["cy"] - ((K_TRUE[1, 2] + 0.5) * s - 0.5)) < 1.5
    # the lens: k1, k2 and k3 trade off against each other, so compare what the model does:
    # undistorting points over the middle 70% of the image, the recovered lens agrees with the true one
    assert len(cam["distortion"]) == 5
    K = np.array([[cam["fx"] / s, 0, (cam["cx"] + 0.5) / s - 0.5], [0, cam["fy"] / s, (cam["cy"] + 0.5) / s - 0.5], [0, 0, 1]])
    gx, gy = np.meshgrid(np.linspace(0.15 * W, 0.85 * W, 9), np.linspace(0.15 * H, 0.85 * H, 7))
    pts = np.stack([gx.ravel(), gy.ravel()], axis=1).reshape(-1, 1, 2)
    true = cv2.undistortPoints(pts, K_TRUE, D_TRUE, P=K_TRUE).reshape(-1, 2)
    est = cv2.undistortPoints(pts, K, np.array(cam["distortion"]), P=K_TRUE).reshape(-1, 2)
    assert np.abs(est - true).max() < 2.5        # px at VGA (principal point and lens together)
    plain = cv2.undistortPoints(pts, K, np.zeros(5), P=K_TRUE).reshape(-1, 2)
    assert np.abs(plain - true).max() > 5.0      # and the distortion is there to be found
    # everything else is as it was: every other line, comments and order included
    old = [ln for ln in BOARD_TEXT.splitlines() if not ln.startswith("fx =")]
    new = [ln for ln in text.splitlines() if not ln.split("=")[0].strip() in ("fx", "fy", "cx", "cy", "distortion")]
    assert new == old
    cfg = load_board(str(board))                              # still a valid board, now with the lens
    s_cam = cfg.settings("camera")
    assert math.isclose(s_cam.fx_px, cam["fx"]) and s_cam.width == 320 and s_cam.mount_height_m == 0.5
    assert "rms reprojection error" in capsys.readouterr().out


def test_dry_run_and_bad_input(images, tmp_path, capsys):
    board = tmp_path / "robot.toml"
    board.write_text(BOARD_TEXT)
    assert cli_main(["calibrate", "camera", "--images", str(images), "--board", str(board), "--dry-run"]) == 0
    assert board.read_text() == BOARD_TEXT
    # the wrong pattern is found in no image: an error, the board untouched
    assert cli_main(["calibrate", "camera", "--images", str(images), "--board", str(board), "--pattern", "7x4"]) == 2
    assert "found in 0 of 16" in capsys.readouterr().err
    assert cli_main(["calibrate", "camera", "--images", str(tmp_path / "none"), "--board", str(board)]) == 2
    assert board.read_text() == BOARD_TEXT
