"""The one exception family of agrinav.

Every known failure raises a subclass of :class:`AgrinavError`; its message names the file,
the record or line, and what was expected. The CLI turns these into one line on stderr and a
non-zero exit code; anything else is a bug and shows a traceback.
"""

from __future__ import annotations


class AgrinavError(Exception):
    """Root of all errors agrinav raises on purpose."""

    exit_code = 1


class InputError(AgrinavError):
    """Bad user input: a missing or unreadable file, a malformed option or config (exit 2)."""

    exit_code = 2


class FormatError(InputError):
    """A file's content is not what its format requires (corrupt, truncated, wrong fields)."""


class ConfigError(InputError):
    """A vehicle, receiver or estimator configuration is invalid."""


class EstimationError(AgrinavError):
    """An estimator could not produce a result from otherwise valid input (exit 1)."""
