"""What every benchmark report states about the machine it ran on."""

from __future__ import annotations

import json
import os
import platform
import sys
from pathlib import Path
from typing import Any


def machine() -> str:
    """Cores, CPU model and Python version, e.g. '2 cores, Intel(R) Xeon(R) Processor, Python 3.11.7'."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{os.cpu_count()} cores, {cpu}, Python {platform.python_version()}"


def run_meta(command: str) -> dict[str, Any]:
    """When, where and under which load a benchmark ran, and its command (the header of its report)."""
    import datetime as dt

    return {"date": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC"), "machine": machine(),
            "load_average": [round(v, 2) for v in os.getloadavg()], "command": command}


def publish(out: Path, stem: str, text: str, command: str, result: dict[str, Any]) -> None:
    """Write a benchmark's report as ``stem.md`` and its figures as ``stem.json`` (with the command and the
    machine), and print the report."""
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{stem}.md").write_text(text)
    (out / f"{stem}.json").write_text(json.dumps({"command": command, "machine": machine(), **result}, indent=2))
    sys.stdout.write(text)
