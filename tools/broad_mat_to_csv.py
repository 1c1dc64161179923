#!/usr/bin/env python3
"""Convert one BROAD trial (`data_mat/<trial>.mat`, MATLAB 5 format) to the CSV layout that
`sans replay --format broad`, the tests and tests/data/broad/broad_error.py read.

    python3 tools/broad_mat_to_csv.py TRIAL.mat OUT.csv

Called by tools/fetch-data.sh on the files it downloads. The layout (tests/data/broad/README.md,
"CSV format"): a header line, then one line per IMU sample, LF line ends, columns

    t_s, gyr_{x,y,z}_rad_s, acc_{x,y,z}_m_s2, mag_{x,y,z}_ut, opt_q{w,x,y,z}, movement

with t_s = i / sampling_rate, every float written as `%.9g` (the 9 significant digits the
committed checksums were made with: full precision would make each trial about twice as large)
and lost truth as `nan`. `opt_pos` is dropped. Needs numpy and scipy
(tools/requirements-fetch.txt).
"""

import sys

import numpy as np
import scipy.io

HEADER = (
    "t_s,gyr_x_rad_s,gyr_y_rad_s,gyr_z_rad_s,acc_x_m_s2,acc_y_m_s2,acc_z_m_s2,"
    "mag_x_ut,mag_y_ut,mag_z_ut,opt_qw,opt_qx,opt_qy,opt_qz,movement"
)


def convert(mat_path: str, csv_path: str) -> int:
    """Writes the CSV; returns its number of sample rows."""
    m = scipy.io.loadmat(mat_path)
    fs_hz = float(np.asarray(m["sampling_rate"]).item())
    gyr, acc, mag, quat = (np.asarray(m[k], dtype=np.float64) for k in ("imu_gyr", "imu_acc", "imu_mag", "opt_quat"))
    movement = np.asarray(m["movement"]).reshape(-1).astype(np.int64)
    n = gyr.shape[0]
    for name, a, cols in (("imu_acc", acc, 3), ("imu_mag", mag, 3), ("opt_quat", quat, 4)):
        if a.shape != (n, cols):
            raise SystemExit(f"{mat_path}: {name} is {a.shape}, expected ({n}, {cols})")
    if gyr.shape != (n, 3) or movement.shape != (n,):
        raise SystemExit(f"{mat_path}: imu_gyr {gyr.shape} / movement {movement.shape} do not match")
    t_s = np.arange(n, dtype=np.float64) / fs_hz
    floats = np.column_stack([t_s, gyr, acc, mag, quat])
    with open(csv_path, "w", newline="\n") as f:
        f.write(HEADER + "\n")
        for row, mv in zip(floats.tolist(), movement.tolist()):
            # `%.9g` of a NaN is "nan", which Rust's f64::from_str and numpy both read.
            f.write(",".join("%.9g" % v for v in row) + f",{mv}\n")
    return n


def main() -> None:
    if len(sys.argv) != 3:
        raise SystemExit(__doc__)
    n = convert(sys.argv[1], sys.argv[2])
    print(f"{sys.argv[2]}: {n} samples", file=sys.stderr)


if __name__ == "__main__":
    main()
