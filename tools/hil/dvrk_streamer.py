#!/usr/bin/env python3
"""A stand-in for a dVRK PSM behind sawSocketStreamer, written from the real sources'
semantics (not from intersync's code), for testing intersync's dVRK link on loopback.

The socket (cisst osaSocket, UDP): never bound to a chosen port, so the first send picks
an ephemeral one; it sends to the configured destination (the streamer configuration's
"ip"/"port") until a datagram arrives, and from then on to the source of the last datagram
it received, whoever sent it (osaSocket::Receive). Datagrams are read into a 1024-byte
buffer (at most 1023 bytes of JSON).

The streamer loop (mtsSocketStreamer::Run), every --period: the arm's queued events first
(operating_state on every change, and the arm's error/warning messages as mtsMessage
{"Counter", "Message", "Timestamp"}), then one datagram per read command (measured_cp,
operating_state, jaw/measured_js), then every command received since the last cycle is
handed to the arm (its effects show in the next cycle). Output is what jsoncpp's FastWriter
writes: compact, keys sorted, a trailing newline. State is a name (cisst >= 1.3) or an
integer (1.2.x, --state-encoding integer).

The arm (mtsIntuitiveResearchKitArm/PSM): joints yaw, pitch (rad), insertion (m) about the
remote centre of motion at the base origin, and the jaw as the trajectory's seventh joint.
move_cp solves the inverse kinematics and plans one synchronised trapezoidal joint
trajectory at the real PSM limits (yaw/pitch 90 deg/s and 90 deg/s^2, insertion 0.2 m/s and
0.2 m/s^2, jaw 3x360 deg/s and 2x360 deg/s^2, each scalable for tests); it raises IsBusy
at start and clears it at the end. jaw/move_jp does the same for the jaw. An unreachable
goal (IK failure) starts nothing: it sends only the error message and IsBusy false.
servo_cp switches to position mode: any trajectory stops, IsBusy clears, and the joints
track the set-point no faster than their velocity limits (the arm's PID cannot jump). hold stops where the arm is.

Faults and forgeries for tests (each at most once): --pose-after S (no measured_cp for the
first S seconds, while operating_state already reports ENABLED), --fault-after S (FAULT state),
--forge-pose-after S (the streamer itself sends measured_cp (0.3, -0.4, 0.5) m), and
--attack {redirect,flap,pose} --attack-after S (a second socket on another port sends
jaw/measured_js, a busy flap, or a wild measured_cp to the destination every period).

Runs until --duration S or SIGTERM; prints its counters as one JSON line on exit. Stdlib only.
"""

import argparse
import json
import math
import signal
import socket
import sys
import time

DEG = math.pi / 180.0
# Joint limits of the reachable workspace (yaw, pitch, insertion) and the jaw.
YAW_MAX = 90 * DEG
PITCH_MAX = 50 * DEG
INSERTION_MIN, INSERTION_MAX = 0.0, 0.24
JAW_MIN, JAW_MAX = -20 * DEG, 80 * DEG
IK_ERROR = "unable to solve inverse kinematics"


def dumps(obj):
    return (json.dumps(obj, separators=(",", ":"), sort_keys=True) + "\n").encode()


def fk(q):
    """Tool tip in the base (RCM) frame from yaw, pitch, insertion."""
    yaw, pitch, ins = q
    return [
        ins * math.sin(yaw) * math.cos(pitch),
        -ins * math.sin(pitch),
        -ins * math.cos(yaw) * math.cos(pitch),
    ]


def ik(p):
    """Joints for tip position p, or None when it is out of the workspace."""
    ins = math.sqrt(sum(v * v for v in p))
    if not (INSERTION_MIN < ins <= INSERTION_MAX):
        return None
    pitch = math.asin(max(-1.0, min(1.0, -p[1] / ins)))
    yaw = math.atan2(p[0], -p[2])
    if abs(yaw) > YAW_MAX or abs(pitch) > PITCH_MAX:
        return None
    return [yaw, pitch, ins]


class Trapezoid:
    """A rest-to-rest profile covering distance 1 at v, a (normalised)."""

    def __init__(self, dist, v, a):
        self.d = abs(dist)
        if self.d == 0:
            self.t_acc, self.t_flat, self.v = 0.0, 0.0, v
            return
        t_acc = v / a
        if a * t_acc * t_acc >= self.d:  # triangle
            t_acc = math.sqrt(self.d / a)
            v = a * t_acc
        self.t_acc, self.v, self.a = t_acc, v, a
        self.t_flat = (self.d - a * t_acc * t_acc) / v if v > 0 else 0.0

    def duration(self):
        return 2 * self.t_acc + self.t_flat

    def fraction(self, t):
        """Covered fraction of the distance at t."""
        if self.d == 0:
            return 1.0
        T = self.duration()
        t = max(0.0, min(T, t))
        if t < self.t_acc:
            s = 0.5 * self.a * t * t
        elif t < self.t_acc + self.t_flat:
            s = 0.5 * self.a * self.t_acc ** 2 + self.v * (t - self.t_acc)
        else:
            r = T - t
            s = self.d - 0.5 * self.a * r * r
        return s / self.d


class Arm:
    def __init__(self, args, now):
        self.name = args.arm
        self.limits = [
            (args.joint_scale * 90 * DEG, args.joint_scale * 90 * DEG),
            (args.joint_scale * 90 * DEG, args.joint_scale * 90 * DEG),
            (args.insertion_scale * 0.2, args.insertion_scale * 0.2),
            (args.jaw_scale * 3 * 360 * DEG, args.jaw_scale * 2 * 360 * DEG),
        ]
        self.q = ik(args.initial) + [args.initial_jaw]
        self.state = "ENABLED"
        self.busy = False
        self.traj = None  # (t0, q0, q1, profile)
        self.servo = None  # position-mode set-point (joints)
        self.last = now
        self.events = []  # queued: ("operating_state", None) or ("error"/"warning", text)
        self.counters = {"commands": 0, "ik_failures": 0, "servo_cancels": 0}
        self.t0 = now

    def set_busy(self, busy):
        if busy != self.busy:
            self.busy = busy
            self.events.append(("operating_state", None))

    def advance(self, now):
        dt, self.last = max(0.0, now - self.last), now
        if self.servo is not None:
            self.q = [q + max(-v * dt, min(v * dt, g - q))
                      for q, g, (v, _) in zip(self.q, self.servo, self.limits)]
        if self.traj is None:
            return
        t0, q0, q1, prof = self.traj
        f = prof.fraction(now - t0)
        self.q = [a + (b - a) * f for a, b in zip(q0, q1)]
        if now - t0 >= prof.duration():
            self.q = list(q1)
            self.traj = None
            self.set_busy(False)

    def plan(self, goal, now):
        # Synchronised: the slowest joint sets the profile, the others follow it scaled.
        worst = None
        for (v, a), a_, b_ in zip(self.limits, self.q, goal):
            d = abs(b_ - a_)
            if d == 0:
                continue
            prof = Trapezoid(1.0, v / d, a / d)
            if worst is None or prof.duration() > worst.duration():
                worst = prof
        if worst is None:
            worst = Trapezoid(0.0, 1.0, 1.0)
        self.servo = None
        self.traj = (now, list(self.q), list(goal), worst)
        self.set_busy(True)
        if worst.duration() == 0:
            self.advance(now)

    def error(self, text):
        self.events.append(("error", self.name + ": " + text))

    def command(self, name, payload, now):
        self.counters["commands"] += 1
        if self.state != "ENABLED":
            return
        self.advance(now)
        if name == "move_cp":
            q = ik(payload["Goal"]["Translation"])
            if q is None:
                self.counters["ik_failures"] += 1
                self.error(IK_ERROR)
                self.busy = False
                self.events.append(("operating_state", None))
                return
            self.plan(q + [self.q[3]], now)
        elif name == "jaw/move_jp":
            jaw = payload["Goal"][0]
            if not (JAW_MIN <= jaw <= JAW_MAX):
                self.events.append(("warning", self.name + ": jaw/move_jp, goal exceeds joint limits"))
                jaw = max(JAW_MIN, min(JAW_MAX, jaw))
            goal = list(self.q[:3]) + [jaw]
            if self.traj is not None:
                goal[:3] = self.traj[2][:3]
            self.plan(goal, now)
        elif name == "servo_cp":
            q = ik(payload["Goal"]["Translation"])
            if self.traj is not None:
                self.counters["servo_cancels"] += 1
            self.traj = None
            self.set_busy(False)
            if q is None:
                self.counters["ik_failures"] += 1
                self.error(IK_ERROR)
                return
            self.servo = q + [self.q[3]]
        elif name == "hold":
            self.servo = None
            self.traj = None
            self.set_busy(False)

    def fault(self):
        self.servo = None
        self.traj = None
        self.state = "FAULT"
        self.busy = False
        self.events.append(("operating_state", None))


def generic(t):
    return {"AutomaticTimestamp": True, "Timestamp": round(t, 6), "Valid": True}


def measured_cp(arm, t, translation=None):
    p = translation if translation is not None else fk(arm.q[:3])
    return {"measured_cp": dict(generic(t), MovingFrame=arm.name, ReferenceFrame=arm.name + "_base",
                                Position={"Rotation": [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]],
                                          "Translation": p})}


def operating_state(arm, t, encoding, busy=None):
    state = arm.state if encoding == "name" else ["UNDEFINED", "DISABLED", "ENABLED", "PAUSED", "FAULT"].index(arm.state)
    return {"operating_state": dict(generic(t), State=state, IsHomed=True,
                                    IsBusy=arm.busy if busy is None else busy)}


def jaw_js(arm, t):
    return {"jaw/measured_js": dict(generic(t), Name=["jaw"], Position=[arm.q[3]], Velocity=None, Effort=None)}


def addr(s):
    host, port = s.rsplit(":", 1)
    return (host, int(port))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dest", type=addr, required=True, help="the streamer config's ip:port (intersync's dvrk.listen)")
    ap.add_argument("--bind-ip", default="127.0.0.1", help="source IP (the port is ephemeral)")
    ap.add_argument("--port-file", help="write the ephemeral port here once known")
    ap.add_argument("--arm", default="PSM1")
    ap.add_argument("--period", type=float, default=0.01)
    ap.add_argument("--state-encoding", choices=["name", "integer"], default="name")
    ap.add_argument("--jaw-scale", type=float, default=1.0, help="jaw velocity and acceleration x this")
    ap.add_argument("--joint-scale", type=float, default=1.0, help="yaw/pitch limits x this")
    ap.add_argument("--insertion-scale", type=float, default=1.0, help="insertion limits x this")
    ap.add_argument("--initial", type=float, nargs=3, default=[0.0, 0.0, -0.12], metavar=("X", "Y", "Z"))
    ap.add_argument("--initial-jaw", type=float, default=0.0)
    ap.add_argument("--duration", type=float, default=600.0)
    ap.add_argument("--pose-after", type=float, default=0.0)
    ap.add_argument("--fault-after", type=float)
    ap.add_argument("--forge-pose-after", type=float)
    ap.add_argument("--attack", choices=["redirect", "flap", "pose"])
    ap.add_argument("--attack-after", type=float, default=0.0)
    args = ap.parse_args()
    if ik(args.initial) is None:
        ap.error("--initial is outside the workspace")

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setblocking(False)
    attacker = None
    if args.attack:
        attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        attacker.bind((args.bind_ip, 0))
    dest = args.dest
    now = time.monotonic()
    start = now
    arm = Arm(args, now)
    c = {"sent": 0, "received": 0, "redirected": 0, "malformed": 0, "unknown_command": 0,
         "forged": 0, "attacks": 0, "errors_sent": 0, "warnings_sent": 0}
    stopping = []
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(1))
    signal.signal(signal.SIGINT, lambda *_: stopping.append(1))
    port_written = False
    faulted = forged = False
    counter = {"error": 0, "warning": 0}
    next_t = now
    first_bind = args.bind_ip != "0.0.0.0"
    if first_bind:
        # Choose the source IP only; the port stays the OS's ephemeral choice, as an unbound
        # socket's first send would pick it.
        sock.bind((args.bind_ip, 0))

    def send(obj):
        nonlocal port_written
        data = dumps(obj)
        try:
            sock.sendto(data, dest)
            c["sent"] += 1
        except OSError:
            pass
        if args.port_file and not port_written:
            with open(args.port_file, "w") as f:
                f.write(str(sock.getsockname()[1]))
            port_written = True

    while not stopping and now - start < args.duration:
        now = time.monotonic()
        t = now - start
        arm.advance(now)
        if args.fault_after is not None and not faulted and t >= args.fault_after:
            faulted = True
            arm.fault()
        # Events first (ProcessQueuedEvents), then the read commands.
        for kind, text in arm.events:
            if kind == "operating_state":
                send(operating_state(arm, t, args.state_encoding))
            else:
                counter[kind] += 1
                c[kind + "s_sent"] += 1
                send({kind: {"Counter": counter[kind], "Message": text, "Timestamp": round(t, 6)}})
        arm.events.clear()
        if args.forge_pose_after is not None and not forged and t >= args.forge_pose_after:
            forged = True
            c["forged"] += 1
            send(measured_cp(arm, t, [0.3, -0.4, 0.5]))
        elif t >= args.pose_after:
            send(measured_cp(arm, t))
        send(operating_state(arm, t, args.state_encoding))
        send(jaw_js(arm, t))
        if attacker is not None and t >= args.attack_after:
            c["attacks"] += 1
            if args.attack == "redirect":
                forged_obj = jaw_js(arm, t)
            elif args.attack == "flap":
                forged_obj = operating_state(arm, t, args.state_encoding, busy=(c["attacks"] % 2 == 1))
            else:
                forged_obj = measured_cp(arm, t, [0.3, -0.4, 0.5])
            attacker.sendto(dumps(forged_obj), args.dest)
        # Commands received since the last cycle.
        while True:
            try:
                data, src = sock.recvfrom(1024)
            except BlockingIOError:
                break
            except OSError:
                break
            c["received"] += 1
            if src != dest:
                c["redirected"] += 1
                dest = src
            try:
                obj = json.loads(data[:1023].decode())
            except (ValueError, UnicodeDecodeError):
                c["malformed"] += 1
                continue
            if not isinstance(obj, dict):
                c["malformed"] += 1
                continue
            for name, payload in obj.items():
                if name in ("move_cp", "servo_cp", "jaw/move_jp", "hold"):
                    try:
                        arm.command(name, payload, time.monotonic())
                    except (KeyError, TypeError, IndexError, ValueError):
                        c["malformed"] += 1
                else:
                    c["unknown_command"] += 1
        next_t += args.period
        delay = next_t - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        else:
            next_t = time.monotonic()
    c.update(arm.counters)
    print(json.dumps(c), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
