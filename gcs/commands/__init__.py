"""The ``gcs`` sub-commands, one a module; each has ``register(sub: Subcommands)`` and a ``run(args)``."""

from __future__ import annotations

import argparse

Subcommands = argparse._SubParsersAction[argparse.ArgumentParser]  # what add_subparsers returns (typeshed's name)
