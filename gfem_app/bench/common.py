"""What every bench shares: the device's name, CSV/JSON/markdown/PNG outputs, progress on stderr."""

from __future__ import annotations

import contextlib
import csv
import json
import logging
import os
from pathlib import Path
import platform
import sys
import time

from gfem_sim.errors import GfemError

_log = logging.getLogger("gfem")


def device_name(dev) -> str:
    """The card's name, or the CPU's model and core count (timings on a CPU are only comparable
    on the same machine)."""
    if dev.is_cuda:
        return dev.name
    model = ""
    try:
        with open("/proc/cpuinfo") as f:
            model = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), "")
    except OSError:
        pass
    return f"cpu ({model or platform.processor() or platform.machine()}, {os.cpu_count()} cores)"


def write_csv(rows, path) -> None:
    """Rows (dicts) as CSV, one column per key any row has, in first-seen order."""
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(dict.fromkeys(k for r in rows for k in r)))
        writer.writeheader()
        writer.writerows(rows)


def log(message: str) -> None:
    """Progress for the benches: the "gfem" logger (stderr), so that stdout stays the table or the JSON."""
    _log.info(message)


def add_output_arguments(parser, csv: bool = False, png: str | None = None) -> None:
    """The output options `write_outputs` honours (png: what the PNG shows, None for none)."""
    parser.add_argument("--json", action="store_true", help="print the results as JSON on stdout")
    parser.add_argument("--out", help="write the results as JSON here")
    if csv:
        parser.add_argument("--csv", help="write the rows as CSV here")
    if png:
        parser.add_argument("--png", help=f"write the {png} as a PNG here")
    parser.add_argument("--markdown", help="write the markdown table here")


def compute_quietly(compute):
    """`compute()` with stdout sent to stderr (Warp's messages must not mix with --json), a
    ValueError (bad arguments) raised as GfemError, and its wall time logged."""
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(sys.stderr):
        try:
            result = compute()
        except ValueError as exc:
            raise GfemError(str(exc)) from None
    log(f"[gfem] bench: {time.perf_counter() - t0:.0f} s")
    return result


def write_outputs(args, result, table: str, png=None, csv: bool = True) -> int:
    """What every bench writes: --out JSON, --csv (if `csv`), --png through `png(result, path)`,
    --markdown; then the table (or with --json the result) on stdout."""
    if getattr(args, "out", None):
        Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    if getattr(args, "csv", None) and csv:
        write_csv(result, args.csv)
    if getattr(args, "png", None) and png is not None:
        png(result, args.png)
    if getattr(args, "markdown", None):
        Path(args.markdown).write_text(table + "\n")
    print(json.dumps(result, indent=2) if args.json else table)
    return 0
