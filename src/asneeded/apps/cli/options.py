"""Ranges the command line enforces on its options, in one place: seeds and stored ids.

Every ``--seed`` of the command line is a whole number from 0 to :data:`SEED_MAX` (the 32-bit
unsigned range: every random generator in the stack takes it, and a programme's derived seeds,
seed + session and seed * 16 + DOF, stay exact). Every stored id (a session id) is a whole number
from 1 to :data:`ID_MAX`, the largest SQLite and PostgreSQL integer key. Out-of-range values are
refused by the parser as a usage error (exit 2) naming the option and the range.
"""

from __future__ import annotations

from typing import Any

import typer

__all__ = ["ID_MAX", "SEED_MAX", "id_argument", "seed_option"]

SEED_MAX = 2**32 - 1
"""Largest ``--seed`` (the smallest is 0)."""

ID_MAX = 2**63 - 1
"""Largest stored id (the smallest is 1): the signed 64-bit integer key of SQLite and
PostgreSQL."""


def seed_option(help: str, default: int = 0) -> Any:
    """A ``--seed`` option taking 0 to :data:`SEED_MAX` (``help`` says what it seeds)."""
    return typer.Option(
        default, "--seed", min=0, max=SEED_MAX, help=f"{help} A whole number from 0 to {SEED_MAX}."
    )


def id_argument(help: str) -> Any:
    """A required id argument taking 1 to :data:`ID_MAX`."""
    return typer.Argument(..., min=1, max=ID_MAX, help=help)
