"""The camera calibration file of the marker tracker: intrinsics, distortion and marker size.

Format: an OpenCV FileStorage file, YAML (`%YAML:1.0`) or JSON, as OpenCV's calibration
samples and `cv2.FileStorage.write` produce it, plus one key for the marker:

  camera_matrix            3x3 opencv-matrix [fx 0 cx; 0 fy cy; 0 0 1], pixels
  distortion_coefficients  1xN or Nx1 opencv-matrix, N in {4, 5, 8, 12, 14} (OpenCV's order
                           k1 k2 p1 p2 [k3 [k4 k5 k6 [s1 s2 s3 s4 [tx ty]]]])
  image_width, image_height  integers, pixels: the frame size the calibration was made at
  marker_length_m          the marker's black square side, metres (0 < L <= 1)

Every error names the file and the key. `CalibrationError.unreadable` tells a file that
cannot be opened (the machine's fault) from one whose content is wrong (bad input).
"""

import math
import os
from dataclasses import dataclass

import cv2
import numpy as np

DISTORTION_COUNTS = (4, 5, 8, 12, 14)
MAX_MARKER_LENGTH_M = 1.0


class CalibrationError(Exception):
    """A calibration file that cannot be used; the message names the file and the key."""

    def __init__(self, message, unreadable=False):
        super().__init__(message)
        self.unreadable = unreadable


@dataclass(frozen=True)
class Calibration:
    camera_matrix: np.ndarray  # 3x3 float64
    distortion: np.ndarray  # (N,) float64
    image_size: tuple  # (width, height), pixels
    marker_length_m: float

    def write(self, path):
        """Write this calibration in the format `load` reads (OpenCV FileStorage)."""
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
        fs.write("image_width", int(self.image_size[0]))
        fs.write("image_height", int(self.image_size[1]))
        fs.write("camera_matrix", self.camera_matrix)
        fs.write("distortion_coefficients", self.distortion.reshape(1, -1))
        fs.write("marker_length_m", float(self.marker_length_m))
        fs.release()


def load(path):
    """Read and validate a calibration file; raises CalibrationError naming file and key."""
    path = str(path)
    try:
        with open(path, "rb"):
            pass
    except OSError as e:
        raise CalibrationError(f"{path}: cannot read the calibration file: {e.strerror}", unreadable=True)
    if os.path.isdir(path):
        raise CalibrationError(f"{path}: is a directory, not a calibration file", unreadable=True)
    try:
        fs = cv2.FileStorage(path, cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as e:
        # The binding wraps the parser's cv2.error in a SystemError.
        cause = e if isinstance(e, cv2.error) else e.__cause__ or e
        reason = getattr(cause, "err", None) or str(cause).strip()
        raise CalibrationError(f"{path}: not an OpenCV FileStorage YAML/JSON file ({reason})")
    if not fs.isOpened():
        raise CalibrationError(f"{path}: not an OpenCV FileStorage YAML/JSON file")
    try:
        return _validate(path, fs)
    finally:
        fs.release()


def _node(path, fs, key):
    node = fs.getNode(key)
    if node.empty() or node.isNone():
        raise CalibrationError(f"{path}: {key}: missing")
    return node


def _matrix(path, fs, key):
    node = _node(path, fs, key)
    m = node.mat() if node.isMap() else None
    if m is None:
        raise CalibrationError(f"{path}: {key}: not an opencv-matrix (rows, cols, dt, data)")
    m = np.asarray(m, dtype=np.float64)
    if not np.all(np.isfinite(m)):
        raise CalibrationError(f"{path}: {key}: holds a value that is not finite")
    return m


def _integer(path, fs, key):
    node = _node(path, fs, key)
    if not node.isInt():
        raise CalibrationError(f"{path}: {key}: not an integer")
    v = int(node.real())
    if v <= 0:
        raise CalibrationError(f"{path}: {key}: {v} is not a positive number of pixels")
    return v


def _validate(path, fs):
    width = _integer(path, fs, "image_width")
    height = _integer(path, fs, "image_height")

    k = _matrix(path, fs, "camera_matrix")
    if k.shape != (3, 3):
        raise CalibrationError(f"{path}: camera_matrix: {k.shape[0]}x{k.shape[1]}, expected 3x3")
    fx, fy, cx, cy = k[0, 0], k[1, 1], k[0, 2], k[1, 2]
    if not (fx > 0 and fy > 0):
        raise CalibrationError(f"{path}: camera_matrix: focal lengths fx = {fx}, fy = {fy} must be > 0 px")
    if k[1, 0] != 0 or not np.allclose(k[2], [0.0, 0.0, 1.0], rtol=0, atol=1e-12):
        raise CalibrationError(f"{path}: camera_matrix: rows 2-3 must be [0 fy cy] and [0 0 1], got {k[1:].tolist()}")
    if not (0 <= cx <= width and 0 <= cy <= height):
        raise CalibrationError(
            f"{path}: camera_matrix: principal point ({cx}, {cy}) px is outside the "
            f"{width}x{height} image (image_width, image_height)"
        )

    d = _matrix(path, fs, "distortion_coefficients")
    if d.ndim != 2 or min(d.shape) != 1 or d.size not in DISTORTION_COUNTS:
        raise CalibrationError(
            f"{path}: distortion_coefficients: {d.shape[0]}x{d.shape[1]}, expected 1xN or Nx1 "
            f"with N in {DISTORTION_COUNTS}"
        )

    node = _node(path, fs, "marker_length_m")
    if not (node.isReal() or node.isInt()):
        raise CalibrationError(f"{path}: marker_length_m: not a number")
    length = node.real()
    if not (math.isfinite(length) and 0 < length <= MAX_MARKER_LENGTH_M):
        raise CalibrationError(f"{path}: marker_length_m: {length} m is outside (0, {MAX_MARKER_LENGTH_M}]")

    return Calibration(k, d.reshape(-1), (width, height), float(length))
