#!/usr/bin/env python3
"""The parameters of a running SANS unit over MAVLink: list, get, set, save to and load from a
.param file as QGroundControl and MAVProxy write them.

    tools/py tools/sans_params.py --connect udpin:0.0.0.0:14550 list [PATTERN]
    tools/py tools/sans_params.py --connect udpout:127.0.0.1:14551 get SANS_K2 SANS_K4
    tools/py tools/sans_params.py set SANS_K2 0.2 SANS_DEV_EN 1
    tools/py tools/sans_params.py save unit.param [--format qgc|mavproxy]
    tools/py tools/sans_params.py load unit.param

File formats (both read, told apart per line):
  qgc       QGroundControl's: '#' comments, then one parameter a line, tab-separated
            `sysid compid NAME VALUE TYPE` (TYPE 9 = MAV_PARAM_TYPE_REAL32, what the unit uses).
            Written by default.
  mavproxy  MAVProxy's `param save`: `NAME VALUE` a line, separated by spaces (or a comma),
            '#' comments.
Values are written as the shortest decimal that gives back the same float32 (at most 9 digits).
Exit codes: 0 done, 1 a parameter was refused or not answered, 2 bad arguments or file.
"""

import argparse
import fnmatch
import math
import os
import struct
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from sans_link import connect, mavlink  # noqa: E402

REAL32 = mavlink.MAV_PARAM_TYPE_REAL32


def f32(x: float) -> float:
    """The float32 the unit holds for x (PARAM_VALUE carries float32)."""
    return struct.unpack("<f", struct.pack("<f", x))[0]


def fmt(v: float) -> str:
    """The shortest decimal that reads back as the same float32 (0.1, not 0.100000001)."""
    for digits in range(1, 10):
        s = repr(float(f"{v:.{digits}g}"))  # 50.0, not 5e+01
        if f32(float(s)) == f32(v):
            return s
    return f"{v:.9g}"


def name_of(m) -> str:
    n = m.param_id
    if isinstance(n, bytes):
        n = n.decode("ascii", "replace")
    return n.rstrip("\x00")


def fetch_all(c, timeout_s: float):
    """Every parameter, as QGroundControl downloads them: the list, then the missing by index
    in batches of 10. Returns {name: (index, value, type)}."""
    c.mav.param_request_list_send(c.target_system, c.target_component)
    got, count = {}, None
    deadline = time.time() + timeout_s
    last = time.time()
    while time.time() < deadline:
        m = c.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
        if m is not None and m.get_srcSystem() == c.target_system:
            count = m.param_count
            got[m.param_index] = (name_of(m), m.param_value, m.param_type)
            last = time.time()
        if count is not None and len(got) >= count:
            break
        if count is not None and time.time() - last > 1.0:
            for i in [i for i in range(count) if i not in got][:10]:
                c.mav.param_request_read_send(c.target_system, c.target_component, b"", i)
            last = time.time()
    if count is None or len(got) < count:
        raise SystemExit(f"sans_params: error: got {len(got)} of {count if count is not None else '?'} parameters within {timeout_s:g} s")
    return {n: (i, v, t) for i, (n, v, t) in got.items()}


def read_one(c, name: str, timeout_s: float):
    for _ in range(3):
        c.mav.param_request_read_send(c.target_system, c.target_component, name.encode(), -1)
        deadline = time.time() + timeout_s / 3
        while time.time() < deadline:
            m = c.recv_match(type=["PARAM_VALUE", "PARAM_ERROR"], blocking=True, timeout=0.2)
            if m is None:
                continue
            if m.get_type() == "PARAM_ERROR" and name_of(m) == name:
                return None
            if m.get_type() == "PARAM_VALUE" and name_of(m) == name:
                return m
    return None


def set_one(c, name: str, value: float, timeout_s: float):
    """PARAM_SET, then the PARAM_VALUE that answers it; returns (ok, value now held)."""
    for _ in range(3):
        c.mav.param_set_send(c.target_system, c.target_component, name.encode(), value, REAL32)
        deadline = time.time() + timeout_s / 3
        while time.time() < deadline:
            m = c.recv_match(type=["PARAM_VALUE", "PARAM_ERROR"], blocking=True, timeout=0.2)
            if m is None or name_of(m) != name:
                continue
            if m.get_type() == "PARAM_ERROR":
                return False, None
            return m.param_value == f32(value), m.param_value
    return False, None


def parse_file(path: str):
    """[(name, value)] from a QGC or MAVProxy .param file; ValueError names the line."""
    out = []
    with open(path, encoding="utf-8") as f:
        for k, raw in enumerate(f, 1):
            line = raw.strip()
            if not line or line.startswith("#"):
                continue
            if "\t" in line:
                cells = line.split("\t")
                if len(cells) < 4:
                    raise ValueError(f"{path} line {k}: a QGC line has sysid, compid, name, value, type")
                name, value = cells[2].strip(), cells[3].strip()
            else:
                cells = line.replace(",", " ").split()
                if len(cells) != 2:
                    raise ValueError(f"{path} line {k}: expected NAME VALUE (MAVProxy) or 5 tab-separated fields (QGC): {line!r}")
                name, value = cells
            try:
                v = float(value)
            except ValueError:
                raise ValueError(f"{path} line {k}: {name} = {value!r} is not a number") from None
            if not math.isfinite(v):
                raise ValueError(f"{path} line {k}: {name} = {value} is not finite")
            if not name or len(name) > 16:
                raise ValueError(f"{path} line {k}: {name!r} is not a MAVLink parameter name (1 to 16 characters)")
            out.append((name, v))
    return out


def write_file(path: str, params, fmt_name: str, sysid: int, compid: int) -> None:
    """Writes atomically: a temporary file beside it, then renamed over it."""
    lines = []
    if fmt_name == "qgc":
        lines.append(f"# Onboard parameters for Vehicle {sysid}, written by tools/sans_params.py")
        lines.append("#")
        lines.append("# Vehicle-Id Component-Id Name Value Type")
        for name, (_, v, t) in sorted(params.items()):
            lines.append(f"{sysid}\t{compid}\t{name}\t{fmt(v)}\t{t}")
    else:
        lines.append("# SANS parameters, written by tools/sans_params.py (MAVProxy format)")
        for name, (_, v, _) in sorted(params.items()):
            lines.append(f"{name:<16} {fmt(v)}")
    tmp = f"{path}.tmp-{os.getpid()}"
    with open(tmp, "w", encoding="utf-8") as f:
        f.write("\n".join(lines) + "\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--connect", default="udpin:0.0.0.0:14550",
                   help="pymavlink URL of the unit (default udpin:0.0.0.0:14550, where `sans run` sends by default; "
                        "udpout:127.0.0.1:PORT for a unit on --link udpin:127.0.0.1:PORT)")
    p.add_argument("--sysid", type=int, help="the unit's system id (default: the first heard)")
    p.add_argument("--compid", type=int, help="the unit's component id (default: the first heard)")
    p.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the unit (default 10)")
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("list", help="every parameter, NAME VALUE a line")
    s.add_argument("pattern", nargs="?", default="*", help="shell pattern of names (default *)")
    s = sub.add_parser("get", help="the value of each NAME")
    s.add_argument("names", nargs="+")
    s = sub.add_parser("set", help="set NAME VALUE pairs; each read back")
    s.add_argument("pairs", nargs="+", metavar="NAME VALUE")
    s = sub.add_parser("save", help="every parameter to a .param file")
    s.add_argument("file")
    s.add_argument("--format", choices=["qgc", "mavproxy"], default="qgc")
    s = sub.add_parser("load", help="set every parameter of a .param file (QGC or MAVProxy)")
    s.add_argument("file")
    a = p.parse_args(argv)

    if a.cmd == "set":
        if len(a.pairs) % 2:
            p.error("set takes NAME VALUE pairs")
        pairs = []
        for n, v in zip(a.pairs[::2], a.pairs[1::2]):
            try:
                x = float(v)
            except ValueError:
                p.error(f"{n} {v}: the value is not a number")
            if not math.isfinite(x):
                p.error(f"{n} {v}: the value is not finite")
            pairs.append((n, x))
    if a.cmd == "load":
        try:
            pairs = parse_file(a.file)
        except (OSError, ValueError) as e:
            print(f"sans_params: error: {e}", file=sys.stderr)
            return 2
        if not pairs:
            print(f"sans_params: error: {a.file} has no parameters", file=sys.stderr)
            return 2

    c = connect(a.connect, a.timeout, a.sysid, a.compid)
    if a.cmd == "list":
        for name, (_, v, _) in sorted(fetch_all(c, a.timeout).items()):
            if fnmatch.fnmatchcase(name, a.pattern):
                print(f"{name:<16} {fmt(v)}")
        return 0
    if a.cmd == "get":
        bad = 0
        for n in a.names:
            m = read_one(c, n, a.timeout)
            if m is None:
                print(f"sans_params: error: {n}: no such parameter on the unit", file=sys.stderr)
                bad += 1
            else:
                print(f"{n:<16} {fmt(m.param_value)}")
        return 1 if bad else 0
    if a.cmd == "save":
        params = fetch_all(c, a.timeout)
        write_file(a.file, params, a.format, c.target_system, c.target_component)
        print(f"sans_params: saved {len(params)} parameters to {a.file} ({a.format})", file=sys.stderr)
        return 0
    # set, load
    bad = 0
    for n, v in pairs:
        ok, now = set_one(c, n, v, a.timeout)
        if ok:
            print(f"{n:<16} {fmt(now)}")
        else:
            why = "refused (unknown name or out of range)" if now is None else f"refused, the unit keeps {fmt(now)}"
            print(f"sans_params: error: {n} = {fmt(v)}: {why}", file=sys.stderr)
            bad += 1
    if a.cmd == "load":
        print(f"sans_params: loaded {len(pairs) - bad} of {len(pairs)} parameters from {a.file}", file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
