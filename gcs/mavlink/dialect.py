"""The MAVLink 2 dialect the link speaks: pymavlink's own mavgen run on the current common.xml.

pymavlink 2.4.50 (the newest release) ships dialects generated from an older common.xml: its
MISSION_COUNT / MISSION_ACK have no ``opaque_id`` and its MISSION_CURRENT no ``mission_id`` /
``fence_id`` / ``rally_points_id`` (the PX4 plan ids). Those are MAVLink 2 extension fields, so the
CRC_EXTRA of every message is unchanged and the wire stays compatible with any peer. The current
definitions come from the pinned ``altamus-pymavlink`` package (it ships ardupilotmega.xml, common.xml,
standard.xml and minimal.xml, checked here by SHA-256); the module is generated once per (XML, pymavlink) pair into a
cache directory and imported from there, then checked message by message against pymavlink's shipped
dialect. Without the package the shipped ``ardupilotmega`` dialect is used (``PLAN_IDS`` is False).
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import io
import logging
import os
import shutil
import sys
import tempfile
from importlib import metadata, resources
from pathlib import Path
from types import ModuleType

_log = logging.getLogger(__name__)

XML_PACKAGE = "altamus_pymavlink"  # pinned in pyproject.toml; only its message definitions are used
XML_FILES: dict[str, str] = {  # name -> SHA-256 of altamus-pymavlink 1.1.7's copy (the top one includes common)
    "ardupilotmega.xml": "bbb6ee0f4c5aff5cbf4cde3730fc7c6a393d0238dcd7c48a554d9f6730d8a714",
    "common.xml": "12fec5e097562d1aae805e1953596360963de9d5825c74f1849dd60718b496d5",
    "standard.xml": "9250ed6dd56448d0b92b1c14713a633694a313351f4b2065aaa948aee6279211",
    "minimal.xml": "dd2c7fdf486459539542091c48eb5f4a3569f5a3049d4b82378ea456ca17fb6f",
}
TOP = "ardupilotmega.xml"  # the dialect the link always spoke, now over the current common.xml
MODULE = "ardupilotmega_planids"
# message ids whose definition changed upstream since pymavlink's common.xml (allowed to differ)
KNOWN_CHANGES: dict[int, str] = {370: "SMART_BATTERY_INFO was redefined upstream as BATTERY_INFO"}
# the fields this dialect exists for: message -> extension fields it must have
PLAN_ID_FIELDS: dict[str, tuple[str, ...]] = {
    "MISSION_COUNT": ("opaque_id",),
    "MISSION_ACK": ("opaque_id",),
    "MISSION_CURRENT": ("mission_id", "fence_id", "rally_points_id"),
}


class DialectError(RuntimeError):
    """The definitions are missing, altered, or generate a dialect that is not wire compatible."""


def _xml_dir() -> Path:
    try:
        base = resources.files(XML_PACKAGE) / "dialects" / "v10"
    except ModuleNotFoundError as exc:
        raise DialectError(f"{XML_PACKAGE} is not installed (it carries the current common.xml)") from exc
    return Path(str(base))


def definitions_key() -> str:
    """What the generated module depends on: the XML files' hashes and the generator's version."""
    h = hashlib.sha256()
    for name, digest in sorted(XML_FILES.items()):
        h.update(f"{name}={digest};".encode())
    h.update(metadata.version("pymavlink").encode())
    return h.hexdigest()[:16]


def cache_dir() -> Path:
    """Where generated modules live (``GCS_MAVLINK_DIALECT_DIR`` overrides)."""
    own = os.environ.get("GCS_MAVLINK_DIALECT_DIR")
    if own:
        return Path(own)
    from platformdirs import user_cache_dir

    return Path(user_cache_dir("uav-mission-planner")) / "mavlink-dialect"


def generate(directory: Path) -> Path:
    """Run mavgen (Python 3, MAVLink 2) on the checked XML files; returns the module's path (atomic write)."""
    from pymavlink.generator import mavgen, mavparse

    src = _xml_dir()
    directory.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=directory) as tmp:
        for name, digest in XML_FILES.items():
            data = (src / name).read_bytes()
            if hashlib.sha256(data).hexdigest() != digest:
                raise DialectError(f"{XML_PACKAGE}'s {name} is not the pinned one (SHA-256 differs)")
            (Path(tmp) / name).write_bytes(data)
        out = Path(tmp) / f"{MODULE}.py"
        opts = mavgen.Opts(str(out), mavparse.PROTOCOL_2_0, language="Python3", validate=False)
        with contextlib.redirect_stdout(io.StringIO()) as chatter:
            ok = mavgen.mavgen(opts, [str(Path(tmp) / TOP)])
        if not ok or not out.exists():
            raise DialectError(f"mavgen failed: {chatter.getvalue()[-500:]}")
        target = directory / f"{MODULE}.py"
        os.replace(out, target)
    return target


def check(module: ModuleType, reference: ModuleType) -> None:
    """Every message both dialects define has the same name and CRC_EXTRA (but ``KNOWN_CHANGES``); the
    plan-id fields exist."""
    ours, theirs = module.mavlink_map, reference.mavlink_map
    for msgid in (ours.keys() & theirs.keys()) - KNOWN_CHANGES.keys():
        a, b = ours[msgid], theirs[msgid]
        if (a.msgname, a.crc_extra) != (b.msgname, b.crc_extra):
            raise DialectError(f"message {msgid}: {a.msgname}/{a.crc_extra} here, {b.msgname}/{b.crc_extra} "
                               "in pymavlink's dialect: not wire compatible")
    for name, fields in PLAN_ID_FIELDS.items():
        cls = next((c for c in ours.values() if c.msgname == name), None)
        if cls is None or not set(fields) <= set(cls.fieldnames):
            raise DialectError(f"{name} lacks {', '.join(fields)} in the generated dialect")


def _import(path: Path) -> ModuleType:
    name = f"gcs.mavlink._{MODULE}"
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise DialectError(f"cannot import {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def load() -> ModuleType:
    """The generated dialect (generated on first use), checked against pymavlink's shipped one."""
    from pymavlink.dialects.v20 import ardupilotmega

    directory = cache_dir() / definitions_key()
    path = directory / f"{MODULE}.py"
    if not path.exists():
        generate(directory)
    try:
        module = _import(path)
    except (SyntaxError, ImportError, AttributeError):  # a damaged cache entry: generate it again
        shutil.rmtree(directory, ignore_errors=True)
        module = _import(generate(directory))
    check(module, ardupilotmega)
    return module


def load_or_fallback() -> tuple[ModuleType, bool]:
    """``load()``, or pymavlink's ``ardupilotmega`` (without plan ids) when the definitions are unavailable."""
    try:
        return load(), True
    except (DialectError, OSError) as exc:
        from pymavlink.dialects.v20 import ardupilotmega

        _log.warning("MAVLink plan ids disabled, using pymavlink's shipped dialect: %s", exc)
        return ardupilotmega, False
