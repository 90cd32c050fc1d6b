"""`make bench`: run contarm's benchmarks and write each one's figures as JSON
under bench/results/<name>.json.

    python bench/run.py               # all
    python bench/run.py ros_latency   # some
"""
from __future__ import annotations

import argparse
import datetime
import importlib
import json
import os
import platform
import sys
import time
from pathlib import Path

BENCH_DIR = Path(__file__).parent
RESULTS_DIR = BENCH_DIR / "results"

# name -> module in bench/ with run() -> dict of figures
BENCHMARKS = {
    "ros_latency": "ros_latency",
    "sim_speed": "sim_speed",
    "dynamics_speed": "dynamics_speed",
    "model_speed": "model_speed",
    "identification": "identification",
    "vibration": "vibration",
    "hw_speed": "hw_speed",
    "vision_speed": "vision_speed",
}


def machine() -> dict:
    return {
        "platform": platform.platform(),
        "machine": platform.machine(),
        "processor": platform.processor() or None,
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", choices=[[], *BENCHMARKS], help="benchmarks to run (default: all)")
    args = parser.parse_args(argv)
    names = args.names or list(BENCHMARKS)
    RESULTS_DIR.mkdir(exist_ok=True)
    sys.path.insert(0, str(BENCH_DIR))
    failed = []
    for name in names:
        print(f"[bench] {name} ...", flush=True)
        started = time.perf_counter()
        try:
            figures = importlib.import_module(BENCHMARKS[name]).run()
        except Exception as error:  # report and go on with the other benchmarks
            print(f"[bench] {name} FAILED: {error!r}", file=sys.stderr)
            failed.append(name)
            continue
        record = {
            "benchmark": name,
            "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "machine": machine(),
            "wall_time_s": round(time.perf_counter() - started, 2),
            "results": figures,
        }
        out = RESULTS_DIR / f"{name}.json"
        out.write_text(json.dumps(record, indent=2) + "\n")
        print(f"[bench] {name} -> {out}")
        print(json.dumps(figures, indent=2))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
