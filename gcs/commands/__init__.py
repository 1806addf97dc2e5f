"""The ``gcs`` sub-commands, one a module; each has ``register(sub: Subcommands)`` and a ``run(args)``."""

from __future__ import annotations

import argparse  # named by the alias below
from typing import TypeAlias

# what add_subparsers returns (typeshed's name; a string, since argparse's class is not generic at run time)
Subcommands: TypeAlias = "argparse._SubParsersAction[argparse.ArgumentParser]"
