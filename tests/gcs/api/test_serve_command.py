"""`gcs serve`: settings from TOML and environment, the loopback rule, and key generation."""

from __future__ import annotations

import io
from pathlib import Path

import pytest

from gcs.cli import main
from gcs.settings import ServiceSettings, hash_api_key, is_loopback, load_settings


def test_toml_then_environment_then_flags(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    toml = tmp_path / "service.toml"
    toml.write_text('port = 9100\nplan_workers = 3\nqueue_limit = 7\ncors_origins = ["https://ops.example"]\n')
    monkeypatch.setenv("GCS_QUEUE_LIMIT", "11")
    monkeypatch.setenv("DATABASE_URL", "postgresql+psycopg://u@db/gcs")
    s = load_settings(toml, port=9200)
    assert (s.port, s.plan_workers, s.queue_limit) == (9200, 3, 11)
    assert s.database_url == "postgresql+psycopg://u@db/gcs" and s.cors_origins == ["https://ops.example"]
    with pytest.raises(ValueError, match="does not exist"):
        load_settings(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("plan_workers = 0\n")
    with pytest.raises(ValueError, match="plan_workers"):
        load_settings(bad)


def test_loopback_rule() -> None:
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.0.2.7") and not is_loopback("example.org")
    ServiceSettings(host="127.0.0.1").check_exposure()
    with pytest.raises(ValueError, match="not loopback"):
        ServiceSettings(host="0.0.0.0").check_exposure()


def test_cli_refuses_exposure_and_makes_keys(capsys: pytest.CaptureFixture[str],
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    assert main(["serve", "--host", "0.0.0.0"]) == 2
    assert "not loopback" in capsys.readouterr().err
    assert main(["serve", "--new-key"]) == 0
    made = capsys.readouterr().out.splitlines()
    key, digest = made[0].rsplit(" ", 1)[1], made[1].rsplit(" ", 1)[1]
    assert digest == hash_api_key(key) and len(key) >= 40
    monkeypatch.setattr("sys.stdin", io.StringIO(f"{key}\n"))
    assert main(["serve", "--hash-key"]) == 0
    assert capsys.readouterr().out.strip() == digest
