"""`gcs serve`: settings from TOML and environment, the loopback rule, and key generation."""

from __future__ import annotations

import io
from pathlib import Path

import pytest
from pydantic import ValidationError

from gcs.cli import main
from gcs.settings import ServiceSettings, hash_api_key, is_loopback, load_settings


def test_toml_then_environment_then_flags(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Keyword overrides beat the environment, which beats the TOML file; sections are TOML tables."""
    toml = tmp_path / "service.toml"
    toml.write_text('port = 9100\n[planning]\nworkers = 3\nqueue_limit = 7\n[security]\n'
                    'cors_origins = ["https://ops.example"]\n[planning.planner.paths]\npopulation = 12\n')
    monkeypatch.setenv("GCS_PLANNING__QUEUE_LIMIT", "11")
    monkeypatch.setenv("DATABASE_URL", "postgresql+psycopg://u@db/gcs")
    s = load_settings(toml, port=9200)
    assert (s.port, s.planning.workers, s.planning.queue_limit) == (9200, 3, 11)
    assert s.database_url == "postgresql+psycopg://u@db/gcs" and s.security.cors_origins == ["https://ops.example"]
    assert s.planning.planner.paths.population == 12 and s.planning.planner.paths.iterations == 50
    with pytest.raises(ValueError, match="does not exist"):
        load_settings(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[planning]\nworkers = 0\n")
    with pytest.raises(ValueError, match=r"planning\.workers"):
        load_settings(bad)


def test_the_flat_names_of_before_the_sections_still_work(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """plan_workers / GCS_PLAN_WORKERS and every other documented flat name land in their section, with the
    same order of precedence (keywords, environment, file); a name given both ways in one place: the section's."""
    toml = tmp_path / "old.toml"
    toml.write_text('plan_workers = 3\nqueue_limit = 7\ncors_origins = ["https://ops.example"]\n'
                    'upload_attempts = 4\nlease_seconds = 40\nmax_tasks = 10\npath_db_dir = "/srv/paths"\n')
    monkeypatch.setenv("GCS_QUEUE_LIMIT", "11")
    monkeypatch.setenv("GCS_API_KEY_HASHES", f'["{hash_api_key("k")}"]')
    s = load_settings(toml, upload_timeout=5.0)
    assert (s.planning.workers, s.planning.queue_limit, s.uploads.attempts, s.uploads.timeout) == (3, 11, 4, 5.0)
    assert s.security.cors_origins == ["https://ops.example"] and s.security.api_key_hashes == [hash_api_key("k")]
    assert (s.replicas.lease_seconds, s.limits.max_tasks, s.planning.path_db_dir) == (40, 10, Path("/srv/paths"))
    monkeypatch.setenv("GCS_PLANNING__QUEUE_LIMIT", "13")  # the environment's nested name beats its flat one
    assert load_settings(toml).planning.queue_limit == 13
    assert ServiceSettings(plan_workers=5, planning={"workers": 6}).planning.workers == 6
    assert ServiceSettings.model_validate({"plan_nice": 4}).planning.nice == 4
    monkeypatch.setenv("GCS_CORS_ORIGINS", "not json")
    with pytest.raises(ValueError, match="GCS_CORS_ORIGINS"):
        ServiceSettings()


def test_settings_are_frozen_once_validated() -> None:
    """A validated settings object (and each section) is never changed afterwards."""
    s = ServiceSettings()
    with pytest.raises(ValidationError):
        s.port = 1  # type: ignore[misc]
    with pytest.raises(ValidationError):
        s.planning.workers = 9  # type: ignore[misc]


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
