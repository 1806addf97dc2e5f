"""configs/planner.toml is the defaults, every parameter of every stage, and loads cleanly."""

from __future__ import annotations

from pathlib import Path

import pytest

from gcs.planner_config import DEFAULT_CONFIG, ConfigError, default_toml, load_planner_settings
from planner.settings import PlannerSettings, merged


def test_config_file_matches_the_settings_defaults() -> None:
    assert DEFAULT_CONFIG.read_text() == default_toml(), "regenerate configs/planner.toml from default_toml()"
    assert load_planner_settings(DEFAULT_CONFIG) == PlannerSettings()


def test_mission_overrides_apply_on_top_of_a_config() -> None:
    base = PlannerSettings.model_validate({"paths": {"population": 30}, "fleet": {"lambda": 0.9}})
    mission_block = PlannerSettings.model_validate({"fleet": {"eta0": 2.0}, "seed": 7})
    s = merged(base, mission_block)
    assert (s.seed, s.paths.population, s.fleet.lambda_, s.fleet.eta0) == (7, 30, 0.9, 2.0)


@pytest.mark.parametrize(
    ("text", "words"),
    [("[paths]\npopulation = 0\n", "paths.population"), ("[paths\n", "not valid TOML"), ("bogus = 1\n", "bogus")],
)
def test_bad_config_names_the_field(tmp_path: Path, text: str, words: str) -> None:
    f = tmp_path / "c.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=words.replace("[", r"\[")):
        load_planner_settings(f)
