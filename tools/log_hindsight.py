#!/usr/bin/env python3
"""What the best fixed log calibration, fitted in hindsight to a whole NMEA log, would achieve.

The unit learns the log's calibration online (SANS_LC_*: the model of
src/estimator/logcal.rs, v = a·w + (b0 + b1·cos ψ + b2·sin ψ)·J·w + c). This tool fits the
same model, or its first terms, by least squares to every 1 s GPS displacement of the whole
log at once, as no unit could (it sees the future), then dead-reckons the back-to-back 192 s
windows from 300 s with it, as `sans replay LOG --dr-windows 192` does, and prints the median
end error over plain dead reckoning's (speed through the water along the compass heading plus
deviation and variation). It is a ceiling for a model, not a result: a ratio the hindsight fit
does not reach, no online learning of that model will.

    tools/py tools/log_hindsight.py tests/data/nmea/*.nmea

Reads RMC (fix, variation), HDG (heading, deviation, variation) and VHW (speed through the
water, knots); each RMC fix takes the newest heading and speed. Needs numpy.
"""
import argparse
import math
import statistics
import sys

import numpy as np

KNOT_M_S = 1852.0 / 3600.0
EARTH_RADIUS_M = 6371000.0
WINDOW_S = 192
FIRST_S = 300
MODELS = {
    "scale + current": 1,
    "+ heading offset": 2,
    "+ once-per-turn offset (the unit's model)": 4,
}


def fields(line):
    line = line.strip()
    if "*" in line:
        line = line[: line.index("*")]
    return line.split(",")


def signed(value, hemisphere, negative):
    return float(value) * (-1.0 if hemisphere == negative else 1.0)


def read_log(path):
    """Epochs (t s, north m, east m, speed through the water m/s, true heading rad)."""
    heading = speed = None
    epochs = []
    origin = None
    with open(path, errors="replace") as f:
        for line in f:
            f_ = fields(line)
            kind = f_[0][3:]
            try:
                if kind == "HDG":
                    dev = signed(f_[2], f_[3], "W") if f_[2] else 0.0
                    var = signed(f_[4], f_[5], "W") if f_[4] else None
                    heading = (float(f_[1]), dev, var)
                elif kind == "VHW":
                    speed = float(f_[5]) * KNOT_M_S if f_[5] else None
                elif kind == "RMC" and f_[2] == "A" and heading and speed is not None:
                    hh = f_[1]
                    t = int(hh[0:2]) * 3600 + int(hh[2:4]) * 60 + float(hh[4:])
                    lat = signed(float(f_[3][:2]) + float(f_[3][2:]) / 60.0, f_[4], "S")
                    lon = signed(float(f_[5][:3]) + float(f_[5][3:]) / 60.0, f_[6], "W")
                    rmc_var = signed(f_[10], f_[11][:1], "W") if f_[10] else 0.0
                    if origin is None:
                        origin = (t, lat, lon)
                    north = math.radians(lat - origin[1]) * EARTH_RADIUS_M
                    east = (math.radians(lon - origin[2]) * EARTH_RADIUS_M
                            * math.cos(math.radians(origin[1])))
                    var = heading[2] if heading[2] is not None else rmc_var
                    psi = math.radians(heading[0] + heading[1] + var)
                    epochs.append((t - origin[0], north, east, speed, psi))
            except (ValueError, IndexError):
                continue
    return np.array(epochs)


def regressor(speed, psi, terms):
    """The model's columns at one epoch (2 × terms+2): a, b0, b1, b2 (the first `terms`), c."""
    w = speed * np.array([math.cos(psi), math.sin(psi)])
    jw = np.array([-w[1], w[0]])
    cols = [w, jw, jw * math.cos(psi), jw * math.sin(psi)][:terms]
    return np.array(cols + [np.array([1.0, 0.0]), np.array([0.0, 1.0])]).T


def fit(e, terms):
    rows, ys = [], []
    for i in range(1, len(e)):
        dt = e[i, 0] - e[i - 1, 0]
        if 0.0 < dt <= 3.0:
            rows.append(regressor(e[i - 1, 3], e[i - 1, 4], terms) * dt)
            ys.append(e[i, 1:3] - e[i - 1, 1:3])
    return np.linalg.lstsq(np.vstack(rows), np.concatenate(ys), rcond=None)[0]


def ratio(e, theta, terms):
    def at(t_s):
        """The first epoch at or after t_s, if one is within 2 s of it."""
        i = int(np.searchsorted(e[:, 0], t_s))
        return i if i < len(e) and e[i, 0] - t_s <= 2.0 else None

    errors, plain_errors = [], []
    start = FIRST_S
    while start + WINDOW_S <= e[-1, 0]:
        i0, i1 = at(start), at(start + WINDOW_S)
        if i0 is not None and i1 is not None:
            pos = e[i0, 1:3].copy()
            plain = pos.copy()
            for i in range(i0, i1):
                dt = e[i + 1, 0] - e[i, 0]
                pos += regressor(e[i, 3], e[i, 4], terms) @ theta * dt
                plain += e[i, 3] * np.array([math.cos(e[i, 4]), math.sin(e[i, 4])]) * dt
            errors.append(np.linalg.norm(pos - e[i1, 1:3]))
            plain_errors.append(np.linalg.norm(plain - e[i1, 1:3]))
        start += WINDOW_S
    return statistics.median(errors), statistics.median(plain_errors), len(errors)


def main():
    parser = argparse.ArgumentParser(
        description="The best fixed log calibration, fitted in hindsight to each whole NMEA log: "
        "the median end error of its 192 s dead-reckoning windows over plain dead reckoning's.")
    parser.add_argument("logs", nargs="+", help="NMEA 0183 logs (RMC, HDG, VHW)")
    paths = parser.parse_args().logs
    print("| log | model fitted to the whole log | windows | median end error m | plain m | ratio |")
    print("|---|---|---:|---:|---:|---:|")
    for path in paths:
        try:
            e = read_log(path)
        except OSError as err:
            sys.exit(f"log_hindsight.py: {path}: {err.strerror}")
        if len(e) < 2 * WINDOW_S:
            sys.exit(f"log_hindsight.py: {path}: fewer than {2 * WINDOW_S} fixes with a heading and a speed")
        for name, terms in MODELS.items():
            err, plain, n = ratio(e, fit(e, terms), terms)
            print(f"| {path.split('/')[-1]} | {name} | {n} | {err:.1f} | {plain:.1f} | {err / plain:.3f} |")


if __name__ == "__main__":
    main()
