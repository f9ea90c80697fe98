"""Marker detection and 6-DoF pose in the camera frame, in intersync's pose convention.

Frames:
- camera frame: OpenCV's, origin at the optical centre, x right and y down in the image,
  z along the optical axis (away from the camera, into the scene);
- marker frame: origin at the centre of the marker's black square, x along its top edge
  (corner 0 -> corner 1 of the printed marker, "right"), y along its left edge (corner 0 ->
  corner 3, "down"), z = x × y into the marker (away from a camera that sees it). A marker
  seen upright and head-on therefore has the identity rotation, so its angles stay far from
  ±π, where roll/pitch/yaw would wrap. (OpenCV's own ArUco frame has y up and z out of the
  marker; it is this frame turned by π about x.)

The pose is the marker frame in the camera frame: p_camera = R·p_marker + t, t in metres,
R = Rz(yaw)·Ry(pitch)·Rx(roll) with angles in radians (intersync's README, "Conventions").
Registering the camera frame to the platform or the arm is a separate step.
"""

import math
from dataclasses import dataclass

import cv2
import numpy as np

# OpenCV's ArUco frame -> our marker frame: a half turn about x (y and z flip).
ARUCO_TO_MARKER = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class Detection:
    pose: tuple  # (x, y, z, roll, pitch, yaw): m, rad
    reprojection_rms_px: float

    @property
    def quality(self):
        """Detection quality in (0, 1]: 1 / (1 + RMS corner reprojection error in px)."""
        return 1.0 / (1.0 + self.reprojection_rms_px)


class NoMarker(Exception):
    """The wanted marker is not in the frame."""


class SeveralMarkers(Exception):
    """The wanted marker id appears more than once: which one is tracked is ambiguous."""


class PoseFailed(Exception):
    """The marker was found but its pose could not be estimated."""


def euler_zyx(r):
    """(roll, pitch, yaw) of R = Rz(yaw)·Ry(pitch)·Rx(roll); pitch in [-π/2, π/2]."""
    pitch = math.asin(max(-1.0, min(1.0, -r[2, 0])))
    roll = math.atan2(r[2, 1], r[2, 2])
    yaw = math.atan2(r[1, 0], r[0, 0])
    return roll, pitch, yaw


def rotation_zyx(roll, pitch, yaw):
    """R = Rz(yaw)·Ry(pitch)·Rx(roll)."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw))
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return rz @ ry @ rx


def dictionary(name):
    """The predefined ArUco/AprilTag dictionary `name` (e.g. DICT_4X4_50, DICT_APRILTAG_36h11)."""
    value = getattr(cv2.aruco, name, None) if name.startswith("DICT_") else None
    if not isinstance(value, int):
        raise ValueError(f"--dictionary: unknown dictionary {name!r} (e.g. DICT_4X4_50, DICT_APRILTAG_36h11)")
    return cv2.aruco.getPredefinedDictionary(value)


class MarkerPose:
    """Finds one marker id in grey images and estimates its pose from a calibration."""

    def __init__(self, calibration, dictionary_name, marker_id):
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        self.detector = cv2.aruco.ArucoDetector(dictionary(dictionary_name), params)
        self.marker_id = marker_id
        self.k = calibration.camera_matrix
        self.d = calibration.distortion
        h = calibration.marker_length_m / 2.0
        # The corner order solvePnP's IPPE_SQUARE requires (ArUco frame, y up).
        self.corners_3d = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])

    def detect(self, grey):
        """The marker's Detection; raises NoMarker, SeveralMarkers or PoseFailed."""
        corners, ids, _ = self.detector.detectMarkers(grey)
        if ids is None:
            raise NoMarker()
        found = [c for c, i in zip(corners, ids.reshape(-1)) if i == self.marker_id]
        if not found:
            raise NoMarker()
        if len(found) > 1:
            raise SeveralMarkers()
        image_pts = found[0].reshape(4, 2).astype(np.float64)
        ok, rvec, tvec = cv2.solvePnP(self.corners_3d, image_pts, self.k, self.d, flags=cv2.SOLVEPNP_IPPE_SQUARE)
        if not ok:
            raise PoseFailed()
        rvec, tvec = cv2.solvePnPRefineLM(self.corners_3d, image_pts, self.k, self.d, rvec, tvec)
        projected, _ = cv2.projectPoints(self.corners_3d, rvec, tvec, self.k, self.d)
        rms = float(np.sqrt(np.mean(np.sum((projected.reshape(4, 2) - image_pts) ** 2, axis=1))))
        r_aruco, _ = cv2.Rodrigues(rvec)
        t = tvec.reshape(3)
        pose = (float(t[0]), float(t[1]), float(t[2])) + euler_zyx(r_aruco @ ARUCO_TO_MARKER)
        if not (all(math.isfinite(v) for v in pose) and math.isfinite(rms) and t[2] > 0):
            raise PoseFailed()
        return Detection(pose, rms)
