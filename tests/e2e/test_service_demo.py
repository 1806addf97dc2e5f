"""`make run`'s demo with --once: service on SQLite, mock fleet of the demo size, demo mission planned
and uploaded through the REST API; exits 0 once every flying vehicle verified, after printing the viewer URL."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import httpx
import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_demo_once(tmp_path: Path) -> None:
    run = subprocess.run(
        [sys.executable, "-m", "gcs.demo", "--once", "--port", "0", "--data-dir", str(tmp_path)],
        capture_output=True, text=True, timeout=300, cwd=ROOT,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    out = run.stdout
    assert re.search(r"^upload done:", out, re.MULTILINE), out
    assert re.search(r"verified\s+\d+/\d+ items verified", out), out
    assert not re.search(r"\b(failed|no-link|mismatch|refused)\b", out.split("upload done:")[1]), out
    url = re.search(r"^viewer: (http://127\.0\.0\.1:\d+/missions/[0-9a-f]{32}/view)$", out, re.MULTILINE)
    assert url is not None, out
    with pytest.raises(httpx.HTTPError):  # --once: the service is gone
        httpx.get(url.group(1), timeout=2)
    assert (tmp_path / "gcs.sqlite3").is_file()
