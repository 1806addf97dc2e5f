"""``gcs import FILE.plan|FILE.geojson|FILE.kml -o MISSION.json``: a mission from an operator's file.

The reader (``gcs.imports``) is chosen by the file's suffix (``--format`` overrides); ``--mission
BASE.json`` supplies what the file cannot hold (fleet, bounds, margin, planner settings). The
result is validated like any mission and written only when valid (exit 2 otherwise, with every
problem by JSON path): nothing is half-imported.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from gcs.commands import Subcommands
from gcs.commands.scenario import compact_json
from gcs.commands.validate import EXIT_INVALID, read_text
from gcs.imports import Imported, ImportError_, from_geojson, from_kml, from_qgc_plan
from gcs.jsontypes import JsonObject
from planner.validation import validate_mission

FORMATS = ("qgc-plan", "geojson", "kml")
_SUFFIX = {".plan": "qgc-plan", ".geojson": "geojson", ".json": "geojson", ".kml": "kml"}


def register(sub: Subcommands) -> None:
    p: argparse.ArgumentParser = sub.add_parser("import", help="a mission from a QGC .plan, GeoJSON or KML file")
    p.add_argument("file", type=Path, help="the file to read (.plan, .geojson, .kml; '-' with --format)")
    p.add_argument("-o", "--output", type=Path, help="mission file to write (default: standard output)")
    p.add_argument("--format", choices=FORMATS, help="the file's format (default: from its suffix)")
    p.add_argument("--mission", type=Path, metavar="BASE.json",
                   help="a mission whose fleet, bounds, margin and settings the import completes")
    p.add_argument("--storey-height", type=float, default=3.0, help="metres per building:levels storey (3.0)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    fmt = args.format or _SUFFIX.get(args.file.suffix.lower())
    if fmt is None:
        print(f"error: {args.file}: unknown suffix; give --format ({', '.join(FORMATS)})", file=sys.stderr)
        return EXIT_INVALID
    raw = read_text(args.file)
    if raw is None:
        return EXIT_INVALID
    base: JsonObject | None = None
    if args.mission is not None:
        base_raw = read_text(args.mission)
        if base_raw is None:
            return EXIT_INVALID
        try:
            base = json.loads(base_raw)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            print(f"error: {args.mission}: not valid JSON ({exc})", file=sys.stderr)
            return EXIT_INVALID
        if not isinstance(base, dict):
            print(f"error: {args.mission}: a mission is a JSON object", file=sys.stderr)
            return EXIT_INVALID
    try:
        imported = read(fmt, raw, base, args.storey_height)
    except ImportError_ as exc:
        print(f"error: {args.file}: {exc}", file=sys.stderr)
        return EXIT_INVALID
    for note in imported.notes:
        print(f"note: {note}", file=sys.stderr)
    report = validate_mission(imported.mission)
    for problem in report.problems:
        print(f"{problem.severity}: {problem}", file=sys.stderr)
    if not report.ok:
        print(f"{args.file}: {len(report.errors)} problem(s); nothing written", file=sys.stderr)
        return EXIT_INVALID
    text = compact_json(imported.mission)
    if args.output is None:
        sys.stdout.write(text)
    else:
        args.output.write_text(text)
        m = report.mission
        assert m is not None
        print(f"wrote {args.output} ({len(m.tasks)} tasks, {len(m.obstacles)} obstacles)", file=sys.stderr)
    return 0


def read(fmt: str, raw: bytes, base: JsonObject | None, storey_height: float = 3.0) -> Imported:
    """Decode ``raw`` as ``fmt`` and turn it into a mission dict (raises ImportError_ with the reason)."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ImportError_(f"not UTF-8 text ({exc.reason})") from None
    if fmt == "kml":
        return from_kml(text, base, storey_height)
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ImportError_(f"not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
    if fmt == "qgc-plan":
        return from_qgc_plan(doc, base)
    imported = from_geojson(doc, base)
    if storey_height != 3.0:
        settings = dict(imported.mission.get("geojson_settings") or {})
        settings["storey_height"] = storey_height
        imported.mission["geojson_settings"] = settings
    return imported
