"""``gcs serve``: the REST service (uvicorn, one process; planning runs in its own worker processes)."""

from __future__ import annotations

import argparse
import secrets
import sys
from pathlib import Path

from pydantic import ValidationError

from gcs.commands import Subcommands


def register(sub: Subcommands) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "serve", help="run the REST service",
        description="Run the mission-planner service. Settings come from GCS_* environment variables "
        "(and DATABASE_URL), over a TOML file given with --config, over the defaults.",
    )
    p.add_argument("--host", help="address to bind (default 127.0.0.1; anything else needs API keys)")
    p.add_argument("--port", type=int, help="TCP port (default 8000)")
    p.add_argument("--config", type=Path, metavar="TOML", help="settings file (keys as in ServiceSettings)")
    p.add_argument("--new-key", action="store_true",
                   help="print a new random API key and its hash for api_key_hashes, then exit")
    p.add_argument("--hash-key", action="store_true", help="read an API key on stdin, print its hash, exit")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from gcs.settings import hash_api_key, load_settings

    if args.new_key:
        key = secrets.token_urlsafe(32)
        print(f"API key (give to the client, not stored anywhere): {key}")
        print(f"hash (put in api_key_hashes / GCS_API_KEY_HASHES): {hash_api_key(key)}")
        return 0
    if args.hash_key:
        print(hash_api_key(sys.stdin.readline().strip()))
        return 0
    overrides = {k: v for k, v in (("host", args.host), ("port", args.port)) if v is not None}
    try:
        settings = load_settings(args.config, **overrides)
        settings.check_exposure()
    except (ValidationError, ValueError) as exc:
        print(f"gcs serve: {exc}", file=sys.stderr)
        return 2
    import uvicorn

    from gcs.api.app import create_app
    from gcs.api.server import header_deadline_protocol

    app = create_app(settings)
    print(f"serving on {settings.base_url()} (database {_redact(settings.database_url)})", flush=True)
    uvicorn.run(app, host=settings.host, port=settings.port, log_level=settings.log_level, access_log=False,
                http=header_deadline_protocol(settings.limits.header_timeout))
    return 0


def _redact(url: str) -> str:
    from sqlalchemy.engine import make_url

    return make_url(url).render_as_string(hide_password=True)
