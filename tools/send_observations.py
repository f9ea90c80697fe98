#!/usr/bin/env python3
"""Reference sender of intersync observation datagrams (little-endian): version 1 (76 bytes)
or, with --hmac-key-file, version 2 (92 bytes: the same 76 bytes with version = 2, then the
first 16 bytes of HMAC-SHA256(key, those 76 bytes)).

Reads a CSV `t,x,y,z,roll,pitch,yaw` (empty field = axis not observed) or generates a sine,
and sends one datagram per row to HOST:PORT at a fixed rate. Capture times are
time.clock_gettime(CLOCK_MONOTONIC) at send time (the CSV's t only orders the rows), so on
the controller's host they are directly comparable with its clock. Python 3 stdlib only.

Layout: magic "ISOB", u16 version=1, u8 valid bits (bit i = axis i), u8 reserved=0,
u64 seq, u64 t_ns, 6 x f64 pose (m, rad), f32 quality in [0, 1] [, 16-byte tag].
The key file holds the key as hex digits (at least 32 bytes), e.g. `openssl rand -hex 32`.

Examples:
  tools/send_observations.py --sine --axis z --amplitude 0.025 --frequency 0.2 --duration 60
  tools/send_observations.py --csv obs.csv --rate 15 --host 127.0.0.1 --port 47800
  tools/send_observations.py --sine --hmac-key-file /etc/intersync/vision.key
"""

import argparse
import csv
import hashlib
import hmac
import math
import random
import socket
import struct
import sys
import time

FORMAT = "<4sHBBQQ6df"
MAGIC = b"ISOB"
VERSION = 1
VERSION_SIGNED = 2
TAG_LEN = 16
MIN_KEY_LEN = 32
AXES = ["x", "y", "z", "roll", "pitch", "yaw"]
assert struct.calcsize(FORMAT) == 76


def encode(seq, t_ns, pose, valid, quality=1.0, key=None):
    """Pack one observation; invalid axes are sent as NaN (the receiver ignores them).
    With `key` (bytes), a version-2 datagram with its truncated HMAC-SHA256 tag."""
    values = [p if valid & (1 << i) else math.nan for i, p in enumerate(pose)]
    version = VERSION if key is None else VERSION_SIGNED
    body = struct.pack(FORMAT, MAGIC, version, valid, 0, seq, t_ns, *values, quality)
    if key is None:
        return body
    return body + hmac.new(key, body, hashlib.sha256).digest()[:TAG_LEN]


def read_key(path):
    """The key from a file of hex digits; errors name the file."""
    try:
        with open(path) as f:
            text = f.read().strip()
    except OSError as e:
        sys.exit(f"{path}: cannot read the HMAC key file: {e.strerror}")
    try:
        key = bytes.fromhex(text)
    except ValueError as e:
        sys.exit(f"{path}: the HMAC key must be hexadecimal digits: {e}")
    if len(key) < MIN_KEY_LEN:
        sys.exit(f"{path}: the HMAC key is {len(key)} bytes, at least {MIN_KEY_LEN} are required")
    return key


def monotonic_ns():
    return int(time.clock_gettime(time.CLOCK_MONOTONIC) * 1e9)


def csv_rows(path):
    """Yield (pose, valid) per data row; errors name the line."""
    with open(path, newline="") as f:
        reader = csv.reader(f)
        header = [h.strip() for h in next(reader, [])]
        if header != ["t"] + AXES:
            sys.exit(f"{path}: line 1: bad header {header}, expected t,x,y,z,roll,pitch,yaw")
        for line, row in enumerate(reader, start=2):
            if not any(c.strip() for c in row):
                continue
            if len(row) != 7:
                sys.exit(f"{path}: line {line}: {len(row)} fields, expected 7")
            pose, valid = [0.0] * 6, 0
            for i, cell in enumerate(row[1:]):
                cell = cell.strip()
                if cell:
                    try:
                        pose[i] = float(cell)
                    except ValueError:
                        sys.exit(f"{path}: line {line}: column {AXES[i]}: {cell!r} is not a number")
                    valid |= 1 << i
            yield pose, valid


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--csv", help="CSV file t,x,y,z,roll,pitch,yaw")
    src.add_argument("--sine", action="store_true", help="generate a sine")
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=47800)
    ap.add_argument("--rate", type=float, default=15.0, help="datagrams per second")
    ap.add_argument("--axis", default="z", choices=AXES, help="sine axis")
    ap.add_argument("--amplitude", type=float, default=0.025, help="sine amplitude (m or rad)")
    ap.add_argument("--frequency", type=float, default=0.2, help="sine frequency, Hz")
    ap.add_argument("--noise", type=float, default=0.0, help="Gaussian noise std added to the sine")
    ap.add_argument("--duration", type=float, default=60.0, help="sine duration, s")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--hmac-key-file", help="send version-2 datagrams tagged with this key (hex file)")
    args = ap.parse_args()
    if not (args.rate > 0):
        sys.exit("--rate must be > 0")
    key = read_key(args.hmac_key_file) if args.hmac_key_file else None

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    dest = (args.host, args.port)
    period = 1.0 / args.rate
    t0 = monotonic_ns()
    rng = random.Random(args.seed)
    axis = AXES.index(args.axis)
    if args.csv:
        rows = csv_rows(args.csv)
    else:
        rows = (None for _ in range(int(args.duration * args.rate)))
    sent = 0
    for seq, row in enumerate(rows):
        deadline = t0 + int(seq * period * 1e9)
        delay = (deadline - monotonic_ns()) * 1e-9
        if delay > 0:
            time.sleep(delay)
        t_ns = monotonic_ns()
        if row is None:
            pose = [0.0] * 6
            t = (t_ns - t0) * 1e-9
            pose[axis] = args.amplitude * math.sin(2 * math.pi * args.frequency * t) + rng.gauss(0.0, args.noise)
            valid = 0x3F
        else:
            pose, valid = row
        sock.sendto(encode(seq, t_ns, pose, valid, key=key), dest)
        sent += 1
    print(f"sent {sent} datagrams to {args.host}:{args.port}", file=sys.stderr)


if __name__ == "__main__":
    main()
