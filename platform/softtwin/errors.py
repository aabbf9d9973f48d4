"""The root of softtwin's own exceptions.

Every error softtwin raises on purpose (bad input, a file it cannot use, a peer that went away) derives
from :class:`SofttwinError`, most also from the builtin that describes it (``ValueError``, ``OSError``),
so that the CLI catches exactly these once and prints one line, while a bug keeps its traceback.
"""

from __future__ import annotations


class SofttwinError(Exception):
    """An error meant for a person: its message says what is wrong and, where it can, what to do."""


class ConfigError(SofttwinError, ValueError):
    """A typed config refused a value (out of range, unknown name, inconsistent with another field).

    The value came from a person (a flag, a profile, a config file); a ``ValueError`` mixin keeps
    ``except ValueError`` callers working.
    """
