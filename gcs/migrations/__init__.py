"""Alembic migrations of the service database (run by ``Store.migrate`` on every start)."""
