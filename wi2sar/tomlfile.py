"""Reading a user's TOML file (lens spec, scenario, onboard config, NIC map) with one-line errors."""

from __future__ import annotations

import tomllib
from pathlib import Path

from wi2sar.errors import UserError


def read_toml(path: str | Path, what: str) -> dict:
    """Parse ``path`` as TOML; a missing file or bad syntax raises UserError naming ``what`` and the file."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except (FileNotFoundError, IsADirectoryError):
        raise UserError(f"{path}: {what} not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{path}: not valid TOML ({exc})") from None
    except UnicodeDecodeError:
        raise UserError(f"{path}: {what} is not a UTF-8 text file") from None
