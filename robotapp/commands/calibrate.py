"""`robotapp calibrate camera --images DIR --board FILE [--pattern 9x6] [--square-mm 25]
[--dry-run]`: OpenCV's chessboard calibration of the forward camera from a directory of
images, written into the board file's [camera] table (fx, fy, cx, cy, distortion). The
rest of the file is kept as it was, comments included; the file is rewritten only when the
new one still loads as a board.

The images may be taken at another resolution than the board's [camera] width x height (a
still at full sensor size, say): the intrinsics are then scaled to the board's resolution,
which needs the same aspect ratio."""
from __future__ import annotations

import datetime
import os
import re
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".pgm", ".ppm", ".tif", ".tiff")


@dataclass
class Calibration:
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, ...]
    width: int
    height: int
    rms_px: float
    used: int
    total: int

    def scaled(self, width: int, height: int) -> "Calibration":
        if (width, height) == (self.width, self.height):
            return self
        sx, sy = width / self.width, height / self.height
        if abs(sx - sy) > 1e-3 * max(sx, sy):
            raise ValueError(f"the images are {self.width}x{self.height} and the board's camera {width}x{height}: "
                             "not the same aspect ratio")
        return Calibration(self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5,
                           self.distortion, width, height, self.rms_px * sx, self.used, self.total)


def parse_pattern(text: str) -> tuple[int, int]:
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not m or int(m.group(1)) < 2 or int(m.group(2)) < 2:
        raise ValueError(f"--pattern: expected inner corners as COLSxROWS such as 9x6, got {text!r}")
    return int(m.group(1)), int(m.group(2))


def calibrate_images(paths: list[Path], pattern: tuple[int, int], square_m: float) -> Calibration:
    import cv2
    cols, rows = pattern
    obj = np.zeros((rows * cols, 3), np.float32)
    obj[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square_m
    obj_pts, img_pts, size = [], [], None
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
    for p in paths:
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        if img is None:
            continue
        if size is None:
            size = (img.shape[1], img.shape[0])
        elif size != (img.shape[1], img.shape[0]):
            raise ValueError(f"{p}: {img.shape[1]}x{img.shape[0]}, but the first image is {size[0]}x{size[1]}")
        found, corners = cv2.findChessboardCorners(img, (cols, rows), cv2.CALIB_CB_ADAPTIVE_THRESH
                                                   | cv2.CALIB_CB_NORMALIZE_IMAGE)
        if not found:
            continue
        corners = cv2.cornerSubPix(img, corners, (5, 5), (-1, -1), criteria)
        obj_pts.append(obj)
        img_pts.append(corners)
    if size is None:
        raise ValueError("no readable image")
    if len(obj_pts) < 3:
        raise ValueError(f"the chessboard ({cols}x{rows} inner corners) was found in {len(obj_pts)} of "
                         f"{len(paths)} images; at least 3 are needed")
    rms, K, dist, _, _ = cv2.calibrateCamera(obj_pts, img_pts, size, None, None)
    d = tuple(float(x) for x in np.asarray(dist).ravel()[:5])
    return Calibration(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), d, size[0], size[1],
                       float(rms), len(obj_pts), len(paths))


def _fmt(v: float) -> str:
    return f"{v:.6g}" if abs(v) >= 1e-3 or v == 0 else f"{v:.6e}"


def update_camera_table(text: str, values: dict[str, str], note: str) -> str:
    """Set `key = value` lines in the [camera] table of a TOML text, keeping everything else."""
    lines = text.splitlines(keepends=True)
    head = next((i for i, ln in enumerate(lines) if re.match(r"\s*\[camera\]\s*(#.*)?$", ln)), None)
    if head is None:
        raise ValueError("the board has no [camera] table")
    end = next((i for i in range(head + 1, len(lines)) if re.match(r"\s*\[", lines[i])), len(lines))
    todo = dict(values)
    for i in range(head + 1, end):
        m = re.match(r"(\s*)([A-Za-z0-9_]+)\s*=", lines[i])
        if m and m.group(2) in todo:
            nl = "\n" if lines[i].endswith("\n") else ""
            lines[i] = f"{m.group(1)}{m.group(2)} = {todo.pop(m.group(2))}   # {note}{nl}"
    if todo:
        at = end
        while at > head + 1 and not lines[at - 1].strip():
            at -= 1
        if at > 0 and not lines[at - 1].endswith("\n"):
            lines[at - 1] += "\n"
        lines[at:at] = [f"{k} = {v}   # {note}\n" for k, v in todo.items()]
    return "".join(lines)


def write_board(board: Path, cal: Calibration) -> str:
    from robotapp.config import load_board
    text = board.read_text()
    data = tomllib.loads(text)
    cam = data.get("camera", {})
    width, height = int(cam.get("width", cal.width)), int(cam.get("height", cal.height))
    cal = cal.scaled(width, height)
    note = f"robotapp calibrate camera {datetime.date.today().isoformat()}, rms {cal.rms_px:.3f} px"
    values = {"fx": _fmt(cal.fx), "fy": _fmt(cal.fy), "cx": _fmt(cal.cx), "cy": _fmt(cal.cy),
              "distortion": "[" + ", ".join(_fmt(d) for d in cal.distortion) + "]"}
    new = update_camera_table(text, values, note)
    tmp = board.with_name(f".{board.name}.calibrate.tmp")
    tmp.write_text(new)
    try:
        load_board(str(tmp))                 # the new file must still be a valid board
        os.replace(tmp, board)
    finally:
        if tmp.exists():
            tmp.unlink()
    return new


def add_arguments(p) -> None:
    p.add_argument("what", choices=["camera"], help="what to calibrate")
    p.add_argument("--images", required=True, help="directory of chessboard images")
    p.add_argument("--board", required=True, help="board file to write the intrinsics into")
    p.add_argument("--pattern", default="9x6", help="inner corners of the chessboard, COLSxROWS (default 9x6)")
    p.add_argument("--square-mm", type=float, default=25.0, help="chessboard square size (default 25 mm)")
    p.add_argument("--dry-run", action="store_true", help="print the result, do not write the board")


def main(args) -> int:
    from hal.errors import ConfigError
    try:
        pattern = parse_pattern(args.pattern)
        images = Path(args.images)
        if not images.is_dir():
            raise ValueError(f"--images: {images} is not a directory")
        paths = sorted(p for p in images.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not paths:
            raise ValueError(f"--images: no images ({', '.join(IMAGE_SUFFIXES)}) in {images}")
        board = Path(args.board)
        if not board.is_file():
            raise ValueError(f"--board: {board} is not a file")
        cal = calibrate_images(paths, pattern, args.square_mm / 1000.0)
    except ValueError as exc:
        print(f"robotapp calibrate: {exc}", file=sys.stderr)
        return 2
    print(f"chessboard found in {cal.used} of {cal.total} images ({cal.width}x{cal.height}); "
          f"rms reprojection error {cal.rms_px:.3f} px")
    print(f"fx {cal.fx:.2f}  fy {cal.fy:.2f}  cx {cal.cx:.2f}  cy {cal.cy:.2f}  distortion "
          + " ".join(f"{d:.5f}" for d in cal.distortion))
    if args.dry_run:
        return 0
    try:
        write_board(board, cal)
    except (ValueError, ConfigError, tomllib.TOMLDecodeError) as exc:
        print(f"robotapp calibrate: {board}: {exc}", file=sys.stderr)
        return 2
    print(f"written to {board} [camera]")
    return 0
