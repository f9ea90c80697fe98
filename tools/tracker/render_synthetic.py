#!/usr/bin/env python3
"""Renders a synthetic test video for the marker tracker: an ArUco marker moving on a known
6-DoF trajectory, seen through an ideal pinhole camera (no distortion).

Writes three files:
- the video (lossless FFV1, so the test measures the tracker, not a codec);
- the ground truth, CSV `frame,t,visible,x,y,z,roll,pitch,yaw`: per frame, its time
  (frame / fps, s), whether the marker is drawn, and the marker pose in the camera frame in
  the tracker's convention (tools/tracker/pose.py: m, rad, R = Rz(yaw)·Ry(pitch)·Rx(roll));
- the calibration file of that camera and marker (tools/tracker/calibration.py's format).

Trajectory: a base pose plus, on every axis, a sine at --frequency with its own amplitude and
phase (x 3 mm, y 2 mm, z 8 mm, roll 2°, pitch 1.5°, yaw 3°), about a marker 0.3 m in front
of the camera, tilted (9°, -6°, 17°) so that the view is never head-on (where a square
marker's pose is least well conditioned).

Rendering: the marker (with a one-cell white margin, on a grey background) is mapped into
the image by the exact plane-to-image homography at --supersample times the resolution
(bilinear), then area-averaged down, then Gaussian noise (σ = --noise grey levels) is added.
`--blank A:B` leaves frames A..B-1 without the marker (repeatable).
"""

import argparse
import math
import sys

import cv2
import numpy as np

from calibration import Calibration
from pose import dictionary, rotation_zyx

BASE_POSE = (0.010, -0.005, 0.300, 0.15, -0.10, 0.30)
AMPLITUDE = (0.003, 0.002, 0.008, math.radians(2.0), math.radians(1.5), math.radians(3.0))
PHASE = (0.0, 0.7, 1.4, 2.1, 2.8, 3.5)
BACKGROUND = 90
TEXTURE_CELL_PX = 100


def pose_at(t, frequency):
    w = 2 * math.pi * frequency * t
    return tuple(b + a * math.sin(w + p) for b, a, p in zip(BASE_POSE, AMPLITUDE, PHASE))


def blank_ranges(specs):
    out = []
    for s in specs:
        try:
            a, b = (int(v) for v in s.split(":"))
        except ValueError:
            sys.exit(f"--blank {s!r}: expected FROM:TO frame indices")
        if not 0 <= a < b:
            sys.exit(f"--blank {s!r}: expected 0 <= FROM < TO")
        out.append((a, b))
    return out


def texture(dict_name, marker_id):
    """The marker image with a one-cell white margin; its black square's side n px and the
    margin q px."""
    d = dictionary(dict_name)
    cells = d.markerSize + 2
    n = cells * TEXTURE_CELL_PX
    marker = cv2.aruco.generateImageMarker(d, marker_id, n, borderBits=1)
    q = TEXTURE_CELL_PX
    tex = np.full((n + 2 * q, n + 2 * q), 255, np.uint8)
    tex[q : q + n, q : q + n] = marker
    return tex, n, q


def render(tex, tex_to_hi, w, h, s):
    """The w x h image of the texture mapped by the homography `tex_to_hi` into the s-times
    supersampled image, area-averaged down. Only the card's bounding box (whole low-res
    pixels, so the averaging blocks stay aligned) is warped."""
    th, tw = tex.shape
    corners = np.array([[-0.5, -0.5], [tw - 0.5, -0.5], [tw - 0.5, th - 0.5], [-0.5, th - 0.5]]).reshape(-1, 1, 2)
    hi = cv2.perspectiveTransform(corners, tex_to_hi).reshape(-1, 2)
    u0, v0 = (max(0, int(math.floor(c / s)) - 2) for c in hi.min(axis=0))
    u1, v1 = (int(math.ceil(c / s)) + 2 for c in hi.max(axis=0))
    u1, v1 = min(w, u1), min(h, v1)
    img = np.full((h, w), float(BACKGROUND))
    if u1 <= u0 or v1 <= v0:
        return img
    shift = np.array([[1.0, 0.0, -s * u0], [0.0, 1.0, -s * v0], [0.0, 0.0, 1.0]])
    roi = cv2.warpPerspective(
        tex, shift @ tex_to_hi, (s * (u1 - u0), s * (v1 - v0)), flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT, borderValue=BACKGROUND,
    )
    img[v0:v1, u0:u1] = cv2.resize(roi, (u1 - u0, v1 - v0), interpolation=cv2.INTER_AREA)
    return img


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--video", required=True, help="output video (.mkv)")
    ap.add_argument("--truth", required=True, help="output ground-truth CSV")
    ap.add_argument("--calibration", required=True, help="output calibration file (.yml or .json)")
    ap.add_argument("--duration", type=float, default=40.0, help="s")
    ap.add_argument("--fps", type=float, default=15.0)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--focal-px", type=float, default=800.0)
    ap.add_argument("--frequency", type=float, default=0.2, help="Hz")
    ap.add_argument("--marker-length-m", type=float, default=0.04)
    ap.add_argument("--dictionary", default="DICT_4X4_50")
    ap.add_argument("--marker-id", type=int, default=7)
    ap.add_argument("--noise", type=float, default=2.0, help="grey levels (σ)")
    ap.add_argument("--supersample", type=int, default=4)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--blank", action="append", default=[], help="FROM:TO frames without the marker")
    args = ap.parse_args()
    blanks = blank_ranges(args.blank)

    w, h, s = args.width, args.height, args.supersample
    cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
    k = np.array([[args.focal_px, 0.0, cx], [0.0, args.focal_px, cy], [0.0, 0.0, 1.0]])
    Calibration(k, np.zeros(5), (w, h), args.marker_length_m).write(args.calibration)
    # Pixel centres of the supersampled image: u_hi = s·u + (s - 1)/2.
    k_hi = np.array([[s * args.focal_px, 0.0, s * cx + (s - 1) / 2], [0.0, s * args.focal_px, s * cy + (s - 1) / 2], [0.0, 0.0, 1.0]])

    tex, n, q = texture(args.dictionary, args.marker_id)
    a = args.marker_length_m / n
    b = -(q - 0.5) * a - args.marker_length_m / 2
    tex_to_plane = np.array([[a, 0.0, b], [0.0, a, b], [0.0, 0.0, 1.0]])

    writer = cv2.VideoWriter(args.video, cv2.VideoWriter_fourcc(*"FFV1"), args.fps, (w, h))
    if not writer.isOpened():
        sys.exit(f"{args.video}: cannot open for writing (FFV1)")
    rng = np.random.default_rng(args.seed)
    frames = int(round(args.duration * args.fps))
    with open(args.truth, "w") as out:
        out.write("frame,t,visible,x,y,z,roll,pitch,yaw\n")
        for i in range(frames):
            t = i / args.fps
            pose = pose_at(t, args.frequency)
            visible = not any(lo <= i < hi for lo, hi in blanks)
            if visible:
                r = rotation_zyx(*pose[3:])
                plane_to_image = k_hi @ np.column_stack([r[:, 0], r[:, 1], np.array(pose[:3])])
                img = render(tex, plane_to_image @ tex_to_plane, w, h, s)
            else:
                img = np.full((h, w), float(BACKGROUND))
            img = np.clip(np.rint(img + rng.normal(0.0, args.noise, img.shape)), 0, 255).astype(np.uint8)
            writer.write(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
            out.write(f"{i},{t!r},{int(visible)}," + ",".join(repr(v) for v in pose) + "\n")
    writer.release()


if __name__ == "__main__":
    main()
