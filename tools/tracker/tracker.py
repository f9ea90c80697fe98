#!/usr/bin/env python3
"""intersync marker tracker: finds one ArUco/AprilTag marker in a camera's frames or a video
file, estimates its 6-DoF pose from a calibration file and sends one observation datagram
per frame to intersync (version 1, or version 2 tagged with --hmac-key-file; the encoding is
tools/send_observations.py's).

Pose: the marker frame in the camera frame (tools/tracker/pose.py): x, y, z in m, roll,
pitch, yaw in rad, R = Rz(yaw)·Ry(pitch)·Rx(roll); all six axes valid; quality =
1 / (1 + RMS corner reprojection error in px). Registering the camera to the platform or
the arm is a separate step.

Capture times (t_ns, CLOCK_MONOTONIC ns, plus --clock-offset-ns):
- camera: the driver's frame time when it is on CLOCK_MONOTONIC (V4L2), else the instant
  the frame was grabbed (--stamp grab forces it);
- video file: --start-ns (default: CLOCK_MONOTONIC when the first frame is read) plus
  frame index / fps; frames are paced to those times unless --no-pace.
The sequence number is the frame index, so a gap means frames without a sent observation.
A frame without the marker is counted (no_marker), never sent.

At the end (end of the file, --max-frames, SIGINT or SIGTERM) one JSON object with the
counters goes to stdout. Exit status: 0 done; 2 bad input (arguments, calibration content,
frame size not the calibration's); 1 when the machine fails (unreadable calibration file or
video, camera that does not open or stops delivering).

Examples:
  tools/tracker/tracker.py --camera 0 --calibration cam.yml
  tools/tracker/tracker.py --video run.mkv --calibration cam.yml --no-pace --port 47800
  tools/tracker/tracker.py --camera 0 --calibration cam.yml --host 10.0.0.2 \\
      --hmac-key-file vision.key --clock-offset-ns -1234567
"""

import argparse
import json
import math
import os
import signal
import socket
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import cv2  # noqa: E402
import send_observations as wire  # noqa: E402
from calibration import CalibrationError, load  # noqa: E402
from pose import MarkerPose, NoMarker, PoseFailed, SeveralMarkers  # noqa: E402

EXIT_SYSTEM = 1
EXIT_INPUT = 2
ALL_AXES = 0x3F
U64_MAX = 2**64 - 1
# A driver frame time is taken as CLOCK_MONOTONIC when it lies within this long before the
# grab returned (and not after it).
DRIVER_STAMP_MAX_AGE_NS = 1_000_000_000
DRIVER_STAMP_MAX_LEAD_NS = 1_000_000


class Failure(Exception):
    def __init__(self, code, message):
        super().__init__(message)
        self.code = code


class VideoFile:
    """Frames of a video file, stamped start + index / fps."""

    name = "video"

    def __init__(self, path, fps, start_ns, pace):
        try:
            with open(path, "rb"):
                pass
        except OSError as e:
            raise Failure(EXIT_SYSTEM, f"{path}: cannot read the video: {e.strerror}")
        self.cap = cv2.VideoCapture(path)
        if not self.cap.isOpened():
            raise Failure(EXIT_SYSTEM, f"{path}: cannot open as a video (not a format OpenCV's FFmpeg reads)")
        self.path = path
        self.fps = fps if fps is not None else self.cap.get(cv2.CAP_PROP_FPS)
        if not (math.isfinite(self.fps) and self.fps > 0):
            raise Failure(EXIT_INPUT, f"{path}: the file gives no frame rate ({self.fps}); pass --fps")
        self.start_ns = start_ns
        self.pace = pace

    def read(self, index):
        """(frame, local capture time ns) or None at the end of the file."""
        ok, frame = self.cap.read()
        if not ok:
            if index == 0:
                raise Failure(EXIT_SYSTEM, f"{self.path}: no frame could be decoded")
            return None
        if self.start_ns is None:
            self.start_ns = wire.monotonic_ns()
        stamp = self.start_ns + round(index * 1e9 / self.fps)
        if self.pace:
            delay = (stamp - wire.monotonic_ns()) * 1e-9
            if delay > 0:
                time.sleep(delay)
        return frame, stamp


class Camera:
    """Frames of a live camera (V4L2), stamped at capture."""

    def __init__(self, index, size, stamp_mode, counters):
        self.cap = cv2.VideoCapture(index, cv2.CAP_V4L2)
        if not self.cap.isOpened():
            raise Failure(EXIT_SYSTEM, f"camera {index}: cannot open (V4L2 device /dev/video{index})")
        self.cap.set(cv2.CAP_PROP_FRAME_WIDTH, size[0])
        self.cap.set(cv2.CAP_PROP_FRAME_HEIGHT, size[1])
        self.index = index
        self.name = None if stamp_mode == "auto" else "grab"
        self.last = None
        self.counters = counters

    def _driver_plausible(self, driver_ns, grab_ns):
        return 0 < driver_ns <= grab_ns + DRIVER_STAMP_MAX_LEAD_NS and grab_ns - driver_ns <= DRIVER_STAMP_MAX_AGE_NS

    def read(self, index):
        while True:
            if not self.cap.grab():
                raise Failure(EXIT_SYSTEM, f"camera {self.index}: grab failed after {index} frames")
            grab_ns = wire.monotonic_ns()
            ok, frame = self.cap.retrieve()
            if not ok:
                raise Failure(EXIT_SYSTEM, f"camera {self.index}: retrieve failed after {index} frames")
            driver_ns = round(self.cap.get(cv2.CAP_PROP_POS_MSEC) * 1e6)
            if self.name is None:
                self.name = "driver" if self._driver_plausible(driver_ns, grab_ns) else "grab"
                if self.name == "grab":
                    print(
                        f"tracker: camera {self.index}: the driver's frame time ({driver_ns} ns) is not on "
                        f"CLOCK_MONOTONIC ({grab_ns} ns); stamping frames when they are grabbed",
                        file=sys.stderr,
                    )
            stamp = driver_ns if self.name == "driver" else grab_ns
            if self.name == "driver" and (not self._driver_plausible(driver_ns, grab_ns) or (self.last is not None and stamp <= self.last)):
                self.counters["bad_stamp"] += 1
                continue
            self.last = stamp
            return frame, stamp


def parse_args(argv):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--camera", type=int, metavar="INDEX", help="V4L2 camera index (/dev/videoINDEX)")
    src.add_argument("--video", metavar="FILE", help="video file")
    ap.add_argument("--calibration", required=True, metavar="FILE", help="OpenCV FileStorage YAML/JSON (see calibration.py)")
    ap.add_argument("--dictionary", default="DICT_4X4_50", help="cv2.aruco predefined dictionary (default DICT_4X4_50)")
    ap.add_argument("--marker-id", type=int, default=0, help="the tracked marker's id (default 0)")
    ap.add_argument("--host", default="127.0.0.1", help="intersync's vision.listen host")
    ap.add_argument("--port", type=int, default=47800, help="intersync's vision.listen port")
    ap.add_argument("--hmac-key-file", metavar="FILE", help="send version-2 datagrams tagged with this key (hex)")
    ap.add_argument("--clock-offset-ns", type=int, default=0, metavar="NS", help="added to every capture time (another host's clock)")
    ap.add_argument("--max-frames", type=int, metavar="N", help="stop after N frames")
    ap.add_argument("--fps", type=float, help="video: frame rate (default: the file's)")
    ap.add_argument("--start-ns", type=int, metavar="NS", help="video: capture time of frame 0 (default: now)")
    ap.add_argument("--pace", action=argparse.BooleanOptionalAction, default=True, help="video: send each frame at its time (default) or as fast as possible")
    ap.add_argument("--stamp", choices=["auto", "grab"], default="auto", help="camera: driver frame time when on CLOCK_MONOTONIC (auto) or grab instant")
    args = ap.parse_args(argv)
    if args.camera is not None and (args.fps is not None or args.start_ns is not None):
        ap.error("--fps and --start-ns apply to --video only")
    if not 0 < args.port < 65536:
        ap.error(f"--port {args.port}: expected 1..65535")
    if args.max_frames is not None and args.max_frames < 1:
        ap.error("--max-frames must be at least 1")
    if args.start_ns is not None and args.start_ns < 0:
        ap.error("--start-ns must be >= 0")
    if args.fps is not None and not (math.isfinite(args.fps) and args.fps > 0):
        ap.error("--fps must be > 0")
    return args


def run(args, counters, stop):
    try:
        cal = load(args.calibration)
    except CalibrationError as e:
        raise Failure(EXIT_SYSTEM if e.unreadable else EXIT_INPUT, str(e))
    try:
        tracker = MarkerPose(cal, args.dictionary, args.marker_id)
    except ValueError as e:
        raise Failure(EXIT_INPUT, str(e))
    key = wire.read_key(args.hmac_key_file) if args.hmac_key_file else None
    if args.video is not None:
        source = VideoFile(args.video, args.fps, args.start_ns, args.pace)
    else:
        source = Camera(args.camera, cal.image_size, args.stamp, counters)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    dest = (args.host, args.port)

    index = 0
    while not stop and (args.max_frames is None or index < args.max_frames):
        got = source.read(index)
        if got is None:
            break
        frame, stamp = got
        counters["stamp"] = source.name
        if index == 0 and (frame.shape[1], frame.shape[0]) != cal.image_size:
            raise Failure(
                EXIT_INPUT,
                f"{args.calibration}: image_width, image_height: the calibration is for "
                f"{cal.image_size[0]}x{cal.image_size[1]} px, the frames are {frame.shape[1]}x{frame.shape[0]} px",
            )
        counters["frames"] += 1
        seq, index = index, index + 1
        grey = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame
        try:
            det = tracker.detect(grey)
        except NoMarker:
            counters["no_marker"] += 1
            continue
        except SeveralMarkers:
            counters["several_markers"] += 1
            continue
        except PoseFailed:
            counters["pose_failed"] += 1
            continue
        t_ns = stamp + args.clock_offset_ns
        if not 0 <= t_ns <= U64_MAX:
            raise Failure(EXIT_INPUT, f"--clock-offset-ns {args.clock_offset_ns}: capture time {t_ns} ns is outside 0..2^64-1")
        try:
            sock.sendto(wire.encode(seq, t_ns, det.pose, ALL_AXES, det.quality, key=key), dest)
            counters["sent"] += 1
        except OSError as e:
            if counters["send_errors"] == 0:
                print(f"tracker: sending to {args.host}:{args.port}: {e}", file=sys.stderr)
            counters["send_errors"] += 1


def main(argv=None):
    args = parse_args(argv)
    counters = dict(frames=0, sent=0, no_marker=0, several_markers=0, pose_failed=0, bad_stamp=0, send_errors=0, stamp=None)
    stop = []

    def request_stop(signum, _frame):
        stop.append(signum)

    signal.signal(signal.SIGINT, request_stop)
    signal.signal(signal.SIGTERM, request_stop)
    code = 0
    try:
        run(args, counters, stop)
    except Failure as e:
        print(f"tracker: {e}", file=sys.stderr)
        code = e.code
    print(json.dumps(counters), flush=True)
    sys.exit(code)


if __name__ == "__main__":
    main()
