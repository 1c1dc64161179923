#!/usr/bin/env python3
"""Runs every cargo fuzz target in fuzz/ until it finds nothing new, and prints a table.

"Nothing new": libFuzzer reports no new coverage feature (no `NEW` line) for --plateau
seconds. A target that still finds new features at --max seconds is stopped there and marked
"still growing", so the table never claims a plateau it did not see. A crash stops its target;
its input is left in fuzz/artifacts/<target>/ (turn it into a regression test, then run again).

Needs a nightly toolchain and cargo-fuzz (`cargo install cargo-fuzz`). Each target's corpus is
fuzz/corpus/<target>/ (kept between runs, not committed); the first run of a target is seeded
from the project's own files, read in place (tests/data: the BROAD head only once
tools/fetch-data.sh has got the trials): configs/*.toml for `config`, lines of the sailing log for the NMEA targets, the head
of a BROAD trial for `broad`.

    tools/fuzz_all.py [--plateau 60] [--max 300] [target ...]
"""

import argparse
import os
import queue
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
FUZZ = ROOT / "fuzz"
# The repository's own data (tests/data: the NMEA logs committed, the BROAD trials got by
# tools/fetch-data.sh); a seed source that is absent just leaves that target unseeded.
DATA = ROOT / "tests" / "data"
TARGETS = [
    "nmea_decode",
    "nmea_assembler",
    "tcm2_decode",
    "line_decode",
    "mavlink_in",
    "record",
    "config",
    "broad",
    "component",
]
# libFuzzer's status lines: "#1234\tNEW    cov: 345 ft: 678 corp: 12/345b ... exec/s: 999 ..."
STATUS = re.compile(
    r"^#(\d+)\s+(\w+)\s+cov: (\d+) ft: (\d+) corp: (\d+)/\S+(?:.*exec/s: (\d+))?"
)


def seeds(target: str) -> Path | None:
    """A directory of seed inputs for `target`, or None."""
    files: list[bytes] = []
    if target == "config":
        files = [p.read_bytes() for p in sorted((ROOT / "configs").glob("*.toml"))]
    elif target in ("nmea_decode", "nmea_assembler"):
        log = DATA / "nmea" / "irene-2014-06-18.nmea"
        if log.exists():
            lines = log.read_bytes().splitlines(keepends=True)[:2000]
            if target == "nmea_decode":
                kinds: dict[bytes, bytes] = {}
                for line in lines:
                    kinds.setdefault(line[:6], line.strip())
                files = list(kinds.values())
            else:
                files = [b"".join(lines[i : i + 20]) for i in range(0, 400, 20)]
    elif target == "broad":
        for trial in sorted((DATA / "broad").glob("*.csv"))[:1]:
            files = [b"".join(trial.read_bytes().splitlines(keepends=True)[:50])]
    if not files:
        return None
    d = Path(tempfile.mkdtemp(prefix=f"sans-seeds-{target}-"))
    for i, data in enumerate(files):
        (d / f"seed{i:04}").write_bytes(data)
    return d


def run(target: str, plateau_s: float, max_s: float) -> dict:
    corpus = FUZZ / "corpus" / target
    corpus.mkdir(parents=True, exist_ok=True)
    extra = seeds(target) if not any(corpus.iterdir()) else None
    cmd = ["cargo", "+nightly", "fuzz", "run", "-O", target, str(corpus)]
    if extra:
        cmd.append(str(extra))
    cmd += ["--", f"-max_total_time={int(max_s) + 5}", "-print_final_stats=1"]
    log_path = FUZZ / f"last-run-{target}.log"
    # Time counts from libFuzzer's INITED line (cargo may build first).
    start = last_new = None
    stats = {"target": target, "execs": 0, "cov": 0, "ft": 0, "corpus": 0, "stop": "?"}
    lines: queue.Queue = queue.Queue()
    with open(log_path, "w") as log:
        p = subprocess.Popen(
            cmd,
            cwd=FUZZ,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            errors="replace",
            start_new_session=True,
        )
        assert p.stderr is not None
        # libFuzzer can be silent for minutes when it finds nothing: read on a thread, so the
        # plateau is checked every second.
        def read_all(stream=p.stderr):
            for x in stream:
                lines.put(x)
            lines.put(None)  # the end

        threading.Thread(target=read_all, daemon=True).start()
        stopped = None
        while True:
            try:
                line = lines.get(timeout=1.0)
            except queue.Empty:
                line = ""
            if line is None:
                break
            log.write(line)
            now = time.monotonic()
            m = STATUS.match(line)
            if m:
                stats.update(
                    execs=int(m[1]), cov=int(m[3]), ft=int(m[4]), corpus=int(m[5])
                )
                if m[2] == "INITED":
                    start = now
                if m[2] in ("NEW", "INITED"):
                    last_new = now
            if stopped is None and start is not None:
                if now - last_new >= plateau_s:
                    stopped = "plateau"
                elif now - start >= max_s:
                    stopped = "still growing"
                if stopped:
                    os.killpg(p.pid, signal.SIGINT)
        code = p.wait()
    end = time.monotonic()
    start = start or end
    last_new = last_new or end
    stats["seconds"] = round(end - start)
    stats["since_new_s"] = round(end - last_new)
    if extra:
        shutil.rmtree(extra, ignore_errors=True)
    crashes = sorted((FUZZ / "artifacts" / target).glob("*")) if (FUZZ / "artifacts" / target).exists() else []
    if stopped:
        stats["stop"] = stopped
    elif code != 0:
        stats["stop"] = "CRASH" if crashes else f"exit {code} (see {log_path.name})"
    else:
        # libFuzzer's own -max_total_time: a quiet stretch no longer than the plateau.
        stats["stop"] = "plateau" if stats["since_new_s"] >= plateau_s else "still growing"
    stats["artifacts"] = [str(c.relative_to(ROOT)) for c in crashes]
    return stats


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plateau", type=float, default=60.0, help="seconds without new coverage")
    ap.add_argument("--max", type=float, default=300.0, help="seconds per target at most")
    ap.add_argument("targets", nargs="*", default=TARGETS)
    a = ap.parse_args()
    if shutil.which("cargo-fuzz") is None:
        print("cargo-fuzz is not installed: cargo install cargo-fuzz", file=sys.stderr)
        return 2
    unknown = [t for t in a.targets if t not in TARGETS]
    if unknown:
        print(f"unknown target(s) {unknown}; the targets are {TARGETS}", file=sys.stderr)
        return 2
    print("| target | s | executions | cov | features | corpus | stopped | crash inputs |")
    print("|---|---|---|---|---|---|---|---|")
    failed = False
    for t in a.targets:
        s = run(t, a.plateau, a.max)
        failed |= bool(s["artifacts"]) or s["stop"].startswith(("CRASH", "exit"))
        print(
            f"| {t} | {s['seconds']} | {s['execs']} | {s['cov']} | {s['ft']} | {s['corpus']} "
            f"| {s['stop']} | {' '.join(s['artifacts']) or 'none'} |",
            flush=True,
        )
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
