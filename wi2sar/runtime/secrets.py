"""Passphrase handling: read from a file, never printed (hidden repr), written only to 0600 files, wiped after.

Generated secret-holding files are listed in a ``.wi2sar-secrets`` manifest in their directory so that
``wi2sar wipe`` can remove them (overwritten with zeros first).
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

from wi2sar.errors import UserError

MANIFEST = ".wi2sar-secrets"


class Secret:
    """A passphrase that does not show itself in repr/str/logs. ``reveal()`` gives the text."""

    __slots__ = ("_value", "source")

    def __init__(self, value: str, source: str = "<secret>"):
        self._value = value
        self.source = source

    def reveal(self) -> str:
        return self._value

    def __repr__(self) -> str:
        return f"Secret(from {self.source}, {len(self._value)} chars)"

    __str__ = __repr__

    def __reduce__(self):
        raise TypeError("a Secret is not picklable")


def check_passphrase(value: str, source: str) -> None:
    """WPA2-PSK: 8..63 printable ASCII characters (or 64 hex digits, a raw PSK). The value is never echoed."""
    if len(value) == 64 and all(c in "0123456789abcdefABCDEF" for c in value):
        return
    if not 8 <= len(value) <= 63:
        raise UserError(f"{source}: passphrase must be 8 to 63 characters (file holds {len(value)})")
    if not all(32 <= ord(c) <= 126 for c in value):
        raise UserError(f"{source}: passphrase must be printable ASCII (WPA2-PSK)")


def read_passphrase(path: str | Path) -> Secret:
    """Read the passphrase (first line, trailing newline removed) from ``path``."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise UserError(f"{path}: cannot read passphrase file ({exc.strerror})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise UserError(f"{path}: passphrase file is not UTF-8 text") from None
    lines = text.splitlines()
    value = lines[0] if lines else ""
    check_passphrase(value, str(path))
    return Secret(value, str(path))


def write_private(path: str | Path, text: str, register: bool = True) -> Path:
    """Write ``text`` to ``path`` with mode 0600 (created that way, never world-readable in between)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, text.encode())
    finally:
        os.close(fd)
    if register:
        _register(path)
    return path


def is_private(path: str | Path) -> bool:
    return stat.S_IMODE(os.stat(path).st_mode) & 0o077 == 0


def _register(path: Path) -> None:
    man = path.parent / MANIFEST
    names = set(man.read_text().split("\n")) if man.exists() else set()
    names.discard("")
    if path.name not in names:
        with open(man, "a") as fh:
            fh.write(path.name + "\n")


def registered(directory: str | Path) -> list[Path]:
    d = Path(directory)
    man = d / MANIFEST
    if not man.exists():
        return []
    return [d / n for n in man.read_text().split("\n") if n and "/" not in n]


def wipe(directory: str | Path, extra: tuple[str | Path, ...] = (), dry_run: bool = False) -> list[Path]:
    """Overwrite and remove every registered secret file in ``directory`` (and ``extra``); returns them."""
    files = [p for p in registered(directory) + [Path(e) for e in extra] if p.is_file()]
    if dry_run:
        return files
    for p in files:
        try:
            size = p.stat().st_size
            with open(p, "r+b") as fh:
                fh.write(b"\0" * size)
                fh.flush()
                os.fsync(fh.fileno())
        except OSError:
            pass
        p.unlink(missing_ok=True)
    man = Path(directory) / MANIFEST
    if man.exists() and not dry_run:
        man.unlink()
    return files
