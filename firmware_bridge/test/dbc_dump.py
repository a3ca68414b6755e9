#!/usr/bin/env python3
"""Prints the messages and signals of a DBC file as JSON, as canmatrix (an independent DBC
reader, Debian's python3-canmatrix) reads them: the second reader of the DBC test."""
import json
import sys

import canmatrix.formats


def main(path):
    db = canmatrix.formats.loadp_flat(path)
    messages = []
    for f in db.frames:
        messages.append({
            "id": f.arbitration_id.id,
            "name": f.name,
            "dlc": f.size,
            "senders": list(f.transmitters),
            "signals": [{
                "name": s.name,
                "start": s.start_bit,
                "length": s.size,
                "intel": bool(s.is_little_endian),
                "signed": bool(s.is_signed),
                "factor": float(s.factor),
                "offset": float(s.offset),
                "minimum": float(s.min),
                "maximum": float(s.max),
                "unit": s.unit,
            } for s in f.signals],
        })
    json.dump({"messages": messages}, sys.stdout)


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: dbc_dump.py FILE.dbc")
    main(sys.argv[1])
