#!/usr/bin/env python3
"""Six CiA 402 drives for intersync's HIL/interop tests, built on independent peers:
canopen.LocalNode answers SDO and NMT and produces heartbeats; python-can's slcan
interface is the CAN adapter. The emulator owns a pty pair for python-can and a second
pty pair for intersync, relaying bytes between the two masters (no socat needed); it
prints `PTY <path>` with intersync's end (use `--can slcan:<path>`).

LocalNode does not consume SYNC nor send TPDOs, so this script subscribes to SYNC
(0x080) and the RPDO1 ids, latches RPDOs on the next SYNC (CSP), sends TPDO1
(statusword + position actual) every Nth SYNC per 0x1800:02 / :06 and the SYNC counter,
and implements the CiA 402 power state machine on controlword writes. The drive-side
limits the master writes are enforced: a latched target is clamped to the software
position limits (0x607D, statusword bit 11), the position moves towards it by at most max
profile velocity (0x607F) × the interpolation period (0x60C2) per SYNC, and a lag beyond
the following-error window (0x6065) faults the drive with EMCY 0x8611. It records to
--out as JSON: SYNC arrival times and counters, every RPDO (time, controlword, target),
per node the NMT commands, the SDO writes it accepted ([index, sub, value]) and the SDO
reads it answered ([index, sub]), how many targets it clamped and how many following
errors it raised, and each drive's final NMT and CiA 402 state.
"""
import argparse
import json
import os
import select
import struct
import sys
import threading
import time
import tty

import can
import canopen
from canopen.objectdictionary import ODRecord, ODVariable, ObjectDictionary
from canopen.objectdictionary import datatypes as dt
from canopen.sdo.exceptions import SdoAbortedError

STATE_BITS = {  # CiA 402 statusword state bits
    "SOD": 0x0040, "RTSO": 0x0021, "SO": 0x0033, "OE": 0x0037, "QS": 0x0017, "FAULT": 0x0008,
}


def transition(state, cw, prev_cw):
    """Drive-side CiA 402 transitions (subset used by the master's walk and quick stop)."""
    if state == "FAULT":
        return "SOD" if (cw & 0x80 and not prev_cw & 0x80) else "FAULT"
    if cw & 0x02 == 0:
        return "SOD"  # disable voltage
    if cw & 0x06 == 0x02:
        return "QS" if state == "OE" else ("SOD" if state in ("RTSO", "SO") else state)
    if state == "QS":
        return state
    if cw & 0x87 == 0x06:
        return "RTSO" if state in ("SOD", "SO", "OE") else state
    if cw & 0x8F == 0x07:
        return "SO" if state in ("RTSO", "OE") else state
    if cw & 0x8F == 0x0F:
        return "OE" if state in ("RTSO", "SO") else state
    return state


def var(name, index, sub, dtype, default, access="rw"):
    v = ODVariable(name, index, sub)
    v.data_type, v.default, v.access_type = dtype, default, access
    return v


def make_od(node_id, initial_position):
    od = ObjectDictionary()

    def record(index, name, members):
        r = ODRecord(name, index)
        for sub, (mname, dtype, default) in members.items():
            r.add_member(var(mname, index, sub, dtype, default))
        od.add_object(r)

    od.add_object(var("Device type", 0x1000, 0, dt.UNSIGNED32, 0x00020192, "ro"))
    od.add_object(var("Communication cycle period", 0x1006, 0, dt.UNSIGNED32, 0))
    record(0x1016, "Consumer heartbeat", {0: ("n", dt.UNSIGNED8, 1), 1: ("c1", dt.UNSIGNED32, 0)})
    od.add_object(var("Producer heartbeat time", 0x1017, 0, dt.UNSIGNED16, 0))
    od.add_object(var("Sync counter overflow", 0x1019, 0, dt.UNSIGNED8, 0))
    record(0x1400, "RPDO1 comm", {1: ("cob", dt.UNSIGNED32, 0x80000200 + node_id), 2: ("type", dt.UNSIGNED8, 0xFF)})
    record(0x1600, "RPDO1 map", {0: ("n", dt.UNSIGNED8, 0), 1: ("m1", dt.UNSIGNED32, 0), 2: ("m2", dt.UNSIGNED32, 0)})
    record(0x1800, "TPDO1 comm", {1: ("cob", dt.UNSIGNED32, 0x80000180 + node_id), 2: ("type", dt.UNSIGNED8, 0xFF), 6: ("start", dt.UNSIGNED8, 0)})
    record(0x1A00, "TPDO1 map", {0: ("n", dt.UNSIGNED8, 0), 1: ("m1", dt.UNSIGNED32, 0), 2: ("m2", dt.UNSIGNED32, 0)})
    od.add_object(var("Controlword", 0x6040, 0, dt.UNSIGNED16, 0))
    od.add_object(var("Statusword", 0x6041, 0, dt.UNSIGNED16, 0x0240, "ro"))
    od.add_object(var("Modes of operation", 0x6060, 0, dt.INTEGER8, 0))
    od.add_object(var("Position actual", 0x6064, 0, dt.INTEGER32, initial_position, "ro"))
    od.add_object(var("Target position", 0x607A, 0, dt.INTEGER32, initial_position))
    record(0x60C2, "Interpolation period", {1: ("value", dt.UNSIGNED8, 1), 2: ("index", dt.INTEGER8, -3)})
    record(0x607D, "Software position limit", {0: ("n", dt.UNSIGNED8, 2), 1: ("min", dt.INTEGER32, -2**31), 2: ("max", dt.INTEGER32, 2**31 - 1)})
    od.add_object(var("Following error window", 0x6065, 0, dt.UNSIGNED32, 0xFFFFFFFF))
    od.add_object(var("Max profile velocity", 0x607F, 0, dt.UNSIGNED32, 0xFFFFFFFF))
    return od


class Drive:
    def __init__(self, network, node_id, initial_position, rec):
        self.id, self.net, self.rec = node_id, network, rec
        self.node = canopen.LocalNode(node_id, make_od(node_id, initial_position))
        network.add_node(self.node)
        self.state, self.last_cw = "SOD", 0
        self.position = self.target = initial_position
        self.pending = None
        self.limited = False
        self.tpdo_armed, self.syncs = False, 0
        self.node.add_read_callback(self.on_read)
        self.node.add_write_callback(self.on_write)
        network.subscribe(0x000, self.on_nmt)
        network.subscribe(0x200 + node_id, self.on_rpdo)

    def u(self, index, sub):
        return int.from_bytes(self.node.get_data(index, sub), "little", signed=False)

    def i(self, index, sub):
        return int.from_bytes(self.node.get_data(index, sub), "little", signed=True)

    def statusword(self):
        return (STATE_BITS[self.state] | 0x0200 | (0x1000 if self.state == "OE" else 0)
                | (0x0800 if self.limited else 0))

    def follow(self, target):
        """One interpolation period of CSP under the drive-side limits."""
        lo, hi = self.i(0x607D, 1), self.i(0x607D, 2)
        self.target = min(max(target, lo), hi)
        self.limited = self.target != target
        if self.limited:
            self.rec["limited"][str(self.id)] = self.rec["limited"].get(str(self.id), 0) + 1
        period_s = self.u(0x60C2, 1) * 10.0 ** self.i(0x60C2, 2)
        step = self.u(0x607F, 0) * period_s
        self.position += int(max(-step, min(step, self.target - self.position)))
        window = self.u(0x6065, 0)
        if window != 0xFFFFFFFF and abs(self.target - self.position) > window:
            self.rec["following_errors"][str(self.id)] = self.rec["following_errors"].get(str(self.id), 0) + 1
            self.state = "FAULT"
            self.net.send_message(0x80 + self.id, struct.pack("<HB5x", 0x8611, 0x01))

    def on_read(self, index, subindex, od):
        self.rec["sdo_reads"].setdefault(str(self.id), []).append([index, subindex])
        if index == 0x6041:
            return self.statusword()
        if index == 0x6064:
            return self.position
        return None

    def on_write(self, index, subindex, od, data):
        value = int.from_bytes(data, "little", signed=False)
        if index == 0x6060 and value != 8:
            raise SdoAbortedError(0x06090030)
        signed = struct.unpack("<i", data)[0] if len(data) == 4 else value
        if (index, subindex) == (0x607D, 1) and signed > self.i(0x607D, 2):
            raise SdoAbortedError(0x06090036)  # max less than min
        if (index, subindex) == (0x607D, 2) and signed < self.i(0x607D, 1):
            raise SdoAbortedError(0x06090036)
        if index in (0x1600, 0x1A00) and self.u(index - 0x200, 1) & 0x80000000 == 0:
            raise SdoAbortedError(0x08000022)
        if index == 0x6040:
            self.apply_cw(value)
        if index == 0x607A:
            self.target = struct.unpack("<i", data)[0]
        self.rec["sdo"].setdefault(str(self.id), []).append([index, subindex, value])

    def apply_cw(self, cw):
        before = self.state
        self.state = transition(self.state, cw, self.last_cw)
        self.last_cw = cw
        if self.state == "OE" and before != "OE":
            self.position = self.target

    def on_nmt(self, can_id, data, timestamp):
        cmd, node = data[0], data[1]
        if node in (0, self.id):
            self.rec["nmt"].setdefault(str(self.id), []).append(cmd)
        if node not in (0, self.id) or cmd not in (0x81, 0x82):
            return
        # reset: restore communication objects, announce boot-up, enter pre-operational
        for index in [i for i in self.node.data_store if 0x1000 <= i <= 0x1FFF]:
            del self.node.data_store[index]
        self.node.nmt.stop_heartbeat()
        self.tpdo_armed, self.syncs, self.pending = False, 0, None
        self.node.nmt.send_command(0x82)
        self.node.nmt.send_command(0x80)

    def on_rpdo(self, can_id, data, timestamp):
        if self.node.nmt.state != "OPERATIONAL" or len(data) < 6:
            return
        cw, target = struct.unpack_from("<Hi", data)
        self.rec["rpdo"].setdefault(str(self.id), []).append([time.time(), cw, target])
        self.pending = (cw, target)

    def on_sync(self, counter):
        if self.node.nmt.state != "OPERATIONAL":
            return
        if self.pending is not None:
            cw, target = self.pending
            self.pending = None
            self.apply_cw(cw)
            if self.state == "OE":
                self.follow(target)
        cob, ttype, start = self.u(0x1800, 1), self.u(0x1800, 2), self.u(0x1800, 6)
        if cob & 0x80000000 or not 1 <= ttype <= 240:
            return
        if counter is not None and start and not self.tpdo_armed:
            self.tpdo_armed = counter == start
            fire = self.tpdo_armed
        else:
            self.syncs += 1
            fire = self.syncs >= ttype
        if fire:
            self.syncs = 0
            self.net.send_message(cob & 0x7FF, struct.pack("<Hi", self.statusword(), self.position))


def relay(fd_a, fd_b, stop):
    while not stop.is_set():
        r, _, _ = select.select([fd_a, fd_b], [], [], 0.1)
        for src in r:
            dst = fd_b if src == fd_a else fd_a
            try:
                data = os.read(src, 65536)
            except OSError:
                continue
            while data:
                data = data[os.write(dst, data):]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nodes", default="1,2,3,4,5,6")
    ap.add_argument("--out", required=True, help="JSON record of SYNC times and RPDOs")
    ap.add_argument("--initial-position", type=int, default=1000)
    ap.add_argument("--duration-s", type=float, default=60.0, help="hard stop")
    ap.add_argument("--idle-exit-s", type=float, default=1.5, help="exit this long after the last SYNC")
    ap.add_argument("--close-after-syncs", type=int, default=0,
                    help="close intersync's end of the pty after this many SYNCs (0: never), as an adapter unplugged")
    args = ap.parse_args()

    ma, sa = os.openpty()  # python-can's end
    mb, sb = os.openpty()  # intersync's end
    tty.setraw(sa)
    tty.setraw(sb)
    stop = threading.Event()
    relay_thread = threading.Thread(target=relay, args=(ma, mb, stop), daemon=True)
    relay_thread.start()

    rec = {"sync": [], "sync_counter": [], "rpdo": {}, "nodes": [], "nmt": {}, "sdo": {}, "sdo_reads": {},
           "limited": {}, "following_errors": {}, "final": {}}
    bus = can.Bus(interface="slcan", channel=os.ttyname(sa), sleep_after_open=0)
    network = canopen.Network(bus)
    network.notifier = can.Notifier(bus, network.listeners, 0.05)
    drives = [Drive(network, int(n), args.initial_position, rec) for n in args.nodes.split(",")]
    rec["nodes"] = [d.id for d in drives]
    for d in drives:  # power-on: boot-up, then pre-operational
        d.node.nmt.send_command(0x82)
        d.node.nmt.send_command(0x80)

    def on_sync(can_id, data, timestamp):
        rec["sync"].append(time.time())
        counter = data[0] if len(data) else None
        rec["sync_counter"].append(counter)
        for d in drives:
            d.on_sync(counter)

    network.subscribe(0x080, on_sync)
    print(f"PTY {os.ttyname(sb)}", flush=True)

    t0 = time.time()
    while time.time() - t0 < args.duration_s:
        time.sleep(0.01)
        if args.close_after_syncs and len(rec["sync"]) >= args.close_after_syncs:
            # the adapter goes away: stop relaying, hang up intersync's end of the pty
            stop.set()
            relay_thread.join(1.0)
            os.close(mb)
            os.close(sb)
            rec["closed_after_syncs"] = len(rec["sync"])
            break
        if rec["sync"] and time.time() - rec["sync"][-1] > args.idle_exit_s:
            break
    for d in drives:
        d.node.nmt.stop_heartbeat()
    network.notifier.stop(1.0)
    rec["final"] = {str(d.id): [d.node.nmt.state, d.state] for d in drives}
    bus.shutdown()
    stop.set()
    with open(args.out, "w") as f:
        json.dump(rec, f)
    print(f"recorded {len(rec['sync'])} SYNC and {sum(len(v) for v in rec['rpdo'].values())} RPDO", flush=True)


if __name__ == "__main__":
    sys.exit(main())
