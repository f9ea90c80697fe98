#!/usr/bin/env python3
"""Checks that python-can's LogReader reads intersync's candump log and that the RPDO
frames in it are exactly the ones the drive emulator received (same ids and payloads,
same order per node). Usage: check_candump.py LOG EMULATOR_RECORD.json"""
import json
import struct
import sys

import can


def main():
    log, record = sys.argv[1], sys.argv[2]
    msgs = list(can.LogReader(log))
    if not msgs:
        print(f"{log}: LogReader read no frames", file=sys.stderr)
        return 1
    rec = json.load(open(record))
    errors = 0
    for node, got in rec["rpdo"].items():
        sent = [
            list(struct.unpack_from("<Hi", bytes(m.data)))
            for m in msgs
            if m.arbitration_id == 0x200 + int(node) and not m.is_extended_id and len(m.data) == 6
        ]
        received = [[cw, target] for _, cw, target in got]
        if sent[: len(received)] != received or len(sent) != len(received):
            print(f"node {node}: log has {len(sent)} RPDOs, emulator received {len(received)}; first difference at "
                  f"{next((i for i, (a, b) in enumerate(zip(sent, received)) if a != b), min(len(sent), len(received)))}",
                  file=sys.stderr)
            errors += 1
    syncs = sum(1 for m in msgs if m.arbitration_id == 0x080)
    print(f"LogReader read {len(msgs)} frames ({syncs} SYNC); RPDOs match for {len(rec['rpdo']) - errors} node(s)")
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main())
