"""The one exception type for user mistakes (bad files, fields, arguments).

The CLI prints ``wi2sar: error: <message>`` on one line and exits with status 2; library callers
catch :class:`UserError`. The message must name the file/field and what was expected.
"""

from __future__ import annotations


class UserError(ValueError):
    """A mistake in user input: bad file, field, value or argument. Message is one line."""

    def __init__(self, message: str):
        super().__init__(" ".join(str(message).split()))


def where(path: object, field: str | None = None) -> str:
    """Format a location for an error message: ``file.toml: [lens] radius_m``."""
    return f"{path}: {field}" if field else str(path)
