#!/usr/bin/env python3
"""Independent reference for benthic's CAN codec, built on cantools and the DBC file.

Usage:
  cantools_check.py DBC encode  < rows.jsonl   # {"message": NAME, "signals": {SIG: physical}}
        prints one line per row: "ID#HEX" (candump style), or "ERR <reason>" if cantools
        refuses the values (out of range, missing signal). For protected messages (those with a
        Crc signal) the Crc is computed here and must not be given.
  cantools_check.py DBC decode  < frames.txt   # "ID#HEX" per line
        prints one JSON object per line: {"message", "signals" (physical, numbers),
        "crc_ok" (null when unprotected), "in_range"}, or {"error": reason}.
  cantools_check.py DBC selftest
        checks the CRC-8 known answer and that the DBC loads in strict mode.

The CRC is re-implemented here bit by bit (not table-driven as in the Rust code):
CRC-8/SAE-J1850, poly 0x1D, init 0xFF, xorout 0xFF, over [id & 0xFF, id >> 8] + payload bytes
except the CRC byte.
"""
import json
import sys

import cantools


def crc8_j1850(data):
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def crc_signal(msg):
    for sig in msg.signals:
        if sig.name == "Crc":
            return sig
    return None


def frame_crc(msg, payload):
    index = crc_signal(msg).start // 8
    data = [msg.frame_id & 0xFF, msg.frame_id >> 8]
    data += [b for i, b in enumerate(payload) if i != index]
    return crc8_j1850(data), index


def encode(db, line):
    row = json.loads(line)
    msg = db.get_message_by_name(row["message"])
    signals = dict(row["signals"])
    protected = crc_signal(msg) is not None
    if protected:
        signals["Crc"] = 0
    try:
        payload = bytearray(msg.encode(signals, strict=True))
    except Exception as e:  # cantools raises EncodeError / KeyError on bad input
        return "ERR " + str(e).replace("\n", " ")
    if protected:
        crc, index = frame_crc(msg, payload)
        payload[index] = crc
    return "%03X#%s" % (msg.frame_id, payload.hex().upper())


def in_range(msg, values):
    for sig in msg.signals:
        tol = abs(sig.scale) * 1e-6
        value = values[sig.name]
        if sig.minimum is not None and value < sig.minimum - tol:
            return False
        if sig.maximum is not None and value > sig.maximum + tol:
            return False
    return True


def decode(db, line):
    ident, _, data = line.strip().partition("#")
    try:
        frame_id, payload = int(ident, 16), bytes.fromhex(data)
    except ValueError:
        return {"error": "not an ID#HEX frame: " + line.strip()}
    try:
        msg = db.get_message_by_frame_id(frame_id)
    except KeyError:
        return {"error": "unknown id " + ident}
    if len(payload) != msg.length:
        return {"error": "dlc %d, expected %d" % (len(payload), msg.length)}
    values = msg.decode(payload, decode_choices=False, scaling=True)
    crc_ok = None
    if crc_signal(msg) is not None:
        crc, index = frame_crc(msg, payload)
        crc_ok = payload[index] == crc
    return {
        "message": msg.name,
        "signals": {k: float(v) for k, v in values.items()},
        "crc_ok": crc_ok,
        "in_range": in_range(msg, values),
    }


def main(argv):
    if len(argv) != 3 or argv[2] not in ("encode", "decode", "selftest"):
        print(__doc__, file=sys.stderr)
        return 2
    db = cantools.database.load_file(argv[1], strict=True)
    mode = argv[2]
    if mode == "selftest":
        check = crc8_j1850(b"123456789")
        print("crc8(123456789) = 0x%02X, %d messages" % (check, len(db.messages)))
        return 0 if check == 0x4B else 1
    for line in sys.stdin:
        if not line.strip():
            continue
        if mode == "encode":
            print(encode(db, line))
        else:
            print(json.dumps(decode(db, line)))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
