"""The store's exceptions."""

from __future__ import annotations


class StoreError(Exception):
    """A store operation failed or was refused; the message names the record or file and why."""


class PrivacyError(StoreError):
    """Input that could identify a person was refused.

    The message names the offending key or rule, never the rejected value, so that the value does
    not end up in a log or a traceback.
    """
