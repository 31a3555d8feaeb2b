"""Pseudonymous patient codes (``sub-0001``): the only way a patient is named in the store."""

from __future__ import annotations

import re
from collections.abc import Iterable

from asneeded.store.errors import PrivacyError

CODE_PATTERN = re.compile(r"sub-[A-Za-z0-9]{1,16}")
"""A patient code is ``sub-`` and 1 to 16 ASCII letters or digits (matched in full)."""

CODE_RULE = "'sub-' followed by 1 to 16 letters or digits, e.g. sub-0001"

_NUMBERED = re.compile(r"sub-([0-9]{1,16})")


def is_valid_code(code: object) -> bool:
    """True when ``code`` is a string that matches :data:`CODE_PATTERN` in full."""
    return isinstance(code, str) and CODE_PATTERN.fullmatch(code) is not None


def validate_code(code: object) -> str:
    """Return ``code`` when it is a pseudonymous code, else raise PrivacyError.

    The message never repeats the refused value: it might be a name.
    """
    if not is_valid_code(code):
        raise PrivacyError(
            f"patient codes must be pseudonymous: {CODE_RULE}; the given code was refused "
            "(store no name, initials or record number in it)"
        )
    assert isinstance(code, str)
    return code


def next_code(existing: Iterable[str]) -> str:
    """The next free numbered code after the highest ``sub-<digits>`` in ``existing``.

    Codes are zero-padded to four digits (``sub-0001``) and grow past ``sub-9999``.
    """
    highest = 0
    for code in existing:
        match = _NUMBERED.fullmatch(code)
        if match is not None:
            highest = max(highest, int(match.group(1)))
    code = f"sub-{highest + 1:04d}"
    return validate_code(code)
