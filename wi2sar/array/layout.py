"""Antenna layouts: where each receive element sits on the lens, as its *look direction*.

An antenna's look direction d_i is the incident direction it is focused on (lens frame, the az/el
convention of :mod:`wi2sar.frames`: az CCW from the nose, el depression, degrees in files). The element
itself sits on the lens surface at the antipode, ``-R d_i``. This matches the authors' layout files.

File formats that load:
- ours (JSON): ``{"format": "wi2sar-layout/1", "name": ..., "antennas": [{"tag", "azimuth_deg",
  "elevation_deg", "nic"?, "chain"?}, ...]}``
- the authors' CSV (``loc_tag,azimuth,elevation``) and YAML (list of ``loc_tag/azimuth/elevation``).
Tags ``TR<nic>_<chain>`` (authors) give the NIC id and chain (1 = a, 2 = b).
"""

from __future__ import annotations

import csv
import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from wi2sar.errors import UserError
from wi2sar.frames import dir_from_azel

FORMAT = "wi2sar-layout/1"
_TAG_RE = re.compile(r"^[A-Za-z]*?(?P<nic>[0-9A-Za-z]+)_(?P<chain>[0-9]+)$")


@dataclass(frozen=True)
class Layout:
    """N antennas by look direction. ``az_deg``/``el_deg``: (N,) degrees, lens frame."""

    tags: tuple[str, ...]
    az_deg: np.ndarray
    el_deg: np.ndarray
    nics: tuple[str, ...] = field(default=())
    chains: tuple[int, ...] = field(default=())
    name: str = ""

    def __post_init__(self):
        n = len(self.tags)
        if self.az_deg.shape != (n,) or self.el_deg.shape != (n,):
            raise UserError(f"layout {self.name!r}: azimuth/elevation must have one value per tag ({n})")
        if len(set(self.tags)) != n:
            raise UserError(f"layout {self.name!r}: duplicate antenna tags")

    @property
    def n(self) -> int:
        return len(self.tags)

    def look_dirs(self) -> np.ndarray:
        """(N, 3) unit look directions in the lens frame (FRD axes)."""
        return dir_from_azel(np.radians(self.az_deg), np.radians(self.el_deg))

    def index(self, tags) -> np.ndarray:
        """Positions of ``tags`` in this layout (raises UserError for an unknown tag)."""
        pos = {t: i for i, t in enumerate(self.tags)}
        missing = [t for t in tags if t not in pos]
        if missing:
            raise UserError(f"layout {self.name!r} has no antenna tagged {', '.join(missing)}")
        return np.array([pos[t] for t in tags], dtype=int)

    def reordered(self, tags) -> Layout:
        """The same layout in the order of ``tags``."""
        idx = self.index(tags)
        return Layout(tuple(tags), self.az_deg[idx], self.el_deg[idx],
                      tuple(self.nics[i] for i in idx) if self.nics else (),
                      tuple(self.chains[i] for i in idx) if self.chains else (), self.name)

    def to_json(self) -> dict:
        ants = []
        for i, t in enumerate(self.tags):
            a = {"tag": t, "azimuth_deg": float(self.az_deg[i]), "elevation_deg": float(self.el_deg[i])}
            if self.nics:
                a["nic"], a["chain"] = self.nics[i], int(self.chains[i])
            ants.append(a)
        return {"format": FORMAT, "name": self.name, "convention": "look directions, lens frame, "
                "az CCW from nose, el depression (docs/conventions.md)", "antennas": ants}

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_json(), indent=1) + "\n")


def from_entries(entries: list[dict], name: str, source: str) -> Layout:
    """Build a layout from dicts with tag/azimuth/elevation (keys in either format)."""
    tags, az, el, nics, chains = [], [], [], [], []
    for k, e in enumerate(entries):
        tag = e.get("tag", e.get("loc_tag"))
        a = e.get("azimuth_deg", e.get("azimuth"))
        b = e.get("elevation_deg", e.get("elevation"))
        if tag is None or a is None or b is None:
            raise UserError(f"{source}: antenna {k + 1} needs tag, azimuth and elevation")
        try:
            a, b = float(a), float(b)
        except (TypeError, ValueError):
            raise UserError(f"{source}: antenna {tag}: azimuth/elevation must be numbers in degrees") from None
        if not (np.isfinite(a) and np.isfinite(b)) or abs(b) > 90 or a <= -999:
            raise UserError(f"{source}: antenna {tag}: expected azimuth in degrees and elevation in [-90, 90]")
        tags.append(str(tag))
        az.append(a % 360.0)
        el.append(b)
        m = _TAG_RE.match(str(tag))
        nic = e.get("nic", m.group("nic") if m else None)
        chain = e.get("chain", int(m.group("chain")) if m else None)
        nics.append(str(nic) if nic is not None else None)
        chains.append(int(chain) if chain is not None else None)
    has_map = all(n is not None for n in nics) and all(c is not None for c in chains)
    return Layout(tuple(tags), np.array(az), np.array(el),
                  tuple(nics) if has_map else (), tuple(chains) if has_map else (), name)


def load_layout(path: str | Path) -> Layout:
    """Load a layout file (ours: .json; the authors': .csv or .yaml). Raises UserError on bad input."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: layout file not found")
    text = path.read_text()
    suffix = path.suffix.lower()
    try:
        if suffix == ".json":
            data = json.loads(text)
            if not isinstance(data, dict) or not isinstance(data.get("antennas"), list):
                raise UserError(f"{path}: expected a JSON object with an 'antennas' list ({FORMAT})")
            return from_entries(data["antennas"], data.get("name", path.stem), str(path))
        if suffix == ".csv":
            rows = list(csv.DictReader(text.splitlines()))
            if not rows or "loc_tag" not in rows[0]:
                raise UserError(f"{path}: expected CSV columns loc_tag,azimuth,elevation")
            return from_entries(rows, path.stem, str(path))
        if suffix in (".yaml", ".yml"):
            import yaml

            data = yaml.safe_load(text)
            if not isinstance(data, list):
                raise UserError(f"{path}: expected a YAML list of loc_tag/azimuth/elevation entries")
            return from_entries([d for d in data if d and d.get("azimuth", 0) != -999], path.stem, str(path))
    except (json.JSONDecodeError, ValueError) as exc:
        if isinstance(exc, UserError):
            raise
        raise UserError(f"{path}: cannot parse layout ({exc})") from None
    raise UserError(f"{path}: unknown layout format {suffix!r}; expected .json, .csv or .yaml")
