"""Planner settings from TOML: the defaults file in ``configs/planner.toml`` and user overrides."""

from __future__ import annotations

import tomllib
from pathlib import Path

from pydantic import BaseModel, ValidationError

from planner.settings import PlannerSettings

DEFAULT_CONFIG = Path(__file__).resolve().parent.parent / "configs" / "planner.toml"


class ConfigError(ValueError):
    """A settings file that cannot be used; the message names the file and the field."""


def load_planner_settings(path: Path | None = None) -> PlannerSettings:
    """Settings from a TOML file (every key optional); the built-in defaults without one."""
    if path is None:
        return PlannerSettings()
    try:
        data = tomllib.loads(path.read_text())
    except OSError as exc:
        raise ConfigError(f"cannot read {path}: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path} is not valid TOML: {exc}") from None
    try:
        return PlannerSettings.model_validate(data)
    except ValidationError as exc:
        first = exc.errors(include_url=False)[0]
        where = ".".join(str(p) for p in first["loc"])
        raise ConfigError(f"{path}: {where}: {first['msg']}") from None


def default_toml() -> str:
    """The defaults as commented TOML: the text of ``configs/planner.toml``."""
    lines = [
        '# Default planner settings: every parameter of every stage. A mission\'s "planner" block,',
        "# or a file passed with --config, overrides any subset. Generated from planner/settings.py",
        "# (tests/gcs/test_planner_config.py keeps the two equal).",
        "",
    ]
    _emit(PlannerSettings(), [], lines)
    return "\n".join(lines).rstrip() + "\n"


def _emit(model: BaseModel, prefix: list[str], lines: list[str]) -> None:
    fields = type(model).model_fields
    nested: list[tuple[str, BaseModel]] = []
    for name, info in fields.items():
        key = info.alias or name
        value = getattr(model, name)
        if isinstance(value, BaseModel):
            nested.append((key, value))
            continue
        if info.description:
            lines.append(f"# {info.description}")
        if value is None:
            lines.append(f"# {key} = (unset)")
        else:
            lines.append(f"{key} = {_toml_value(value)}")
    for key, sub in nested:
        lines.append("")
        lines.append(f"[{'.'.join([*prefix, key])}]")
        _emit(sub, [*prefix, key], lines)


def _toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    return repr(v)
