"""When and where a benchmark ran: the ``date`` and ``machine`` of its results.json section.

`bench/report.py` puts both in the header of docs/benchmarks.md, grouped by value.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import os
import platform
from pathlib import Path


def cpu_model() -> str:
    """Return the processor's name (/proc/cpuinfo's model name where there is one)."""
    model = platform.processor() or platform.machine()
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return model


def run_info() -> dict[str, str]:
    """Return {"date": UTC minute the run started, "machine": processor, cores, OS}."""
    return {"date": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
            "machine": f"{cpu_model()}, {os.cpu_count()} cores, "
                       f"{platform.system()} {platform.release()}"}


def save_section(out: Path, key: str, section: object) -> None:
    """Write one section of ``out/results.json``, keeping the other benchmarks' sections."""
    import json

    out.mkdir(parents=True, exist_ok=True)
    path = out / "results.json"
    results = json.loads(path.read_text()) if path.is_file() else {}
    results[key] = section
    path.write_text(json.dumps(results, indent=1) + "\n")
