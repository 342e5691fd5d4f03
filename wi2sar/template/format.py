"""Template file format ``wi2sar-template/1``: one ``.npz`` holding the grid, dB values and JSON metadata.

A template is the receive gain (dB, relative or dBi) of an antenna against the incident direction,
expressed in the antenna's local spherical frame around its look direction d:

    theta: angle between the incident direction u and d, 0..180 deg (0 = focal direction);
    phi:   angle around d, from the local reference axis e1 toward e2 (see ``antenna_frames`` in
           :mod:`wi2sar.template.lookup`), 0..360 deg; one phi sample = axisymmetric template.

npz arrays: ``theta_deg`` (T,), ``phi_deg`` (P,), ``gain_db`` (P, T), ``meta_json`` (0-d str).
``meta``: ``format``, ``source`` ("model" | "measured"), ``freq_hz``, ``lens_name``, ``lens_hash``,
``peak_db``, ``hpbw_deg`` (if known), ``conventions`` and free-form ``provenance`` (command, inputs, fits).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from wi2sar.errors import UserError

FORMAT = "wi2sar-template/1"


@dataclass(frozen=True)
class Template:
    """theta_deg: (T,) ascending in [0, 180]; phi_deg: (P,) ascending in [0, 360); gain_db: (P, T)."""

    theta_deg: np.ndarray
    phi_deg: np.ndarray
    gain_db: np.ndarray
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        t, p, g = self.theta_deg, self.phi_deg, self.gain_db
        if t.ndim != 1 or p.ndim != 1 or g.shape != (p.size, t.size):
            raise UserError(f"template: gain_db must have shape (phi, theta) = ({p.size}, {t.size}), "
                            f"got {g.shape}")
        if t.size < 2 or np.any(np.diff(t) <= 0) or t[0] < 0 or t[-1] > 180:
            raise UserError("template: theta_deg must be ascending within [0, 180]")
        if np.any(np.diff(p) <= 0) or p[0] < 0 or p[-1] >= 360:
            raise UserError("template: phi_deg must be ascending within [0, 360)")
        if not np.all(np.isfinite(g)):
            raise UserError("template: gain_db has NaN or infinite values")

    @property
    def axisymmetric(self) -> bool:
        return self.phi_deg.size == 1

    def cut_db(self, phi_deg: float = 0.0) -> np.ndarray:
        """(T,) gain against theta at the phi sample nearest ``phi_deg``."""
        k = int(np.argmin(np.abs(((self.phi_deg - phi_deg) + 180) % 360 - 180)))
        return self.gain_db[k]


def save_template(path: str | Path, template: Template) -> Path:
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_suffix(".npz")
    meta = {"format": FORMAT, **template.meta}
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, theta_deg=template.theta_deg, phi_deg=template.phi_deg,
                            gain_db=template.gain_db, meta_json=np.array(json.dumps(meta)))
    except OSError as exc:
        raise UserError(f"{path}: cannot write template ({exc.strerror})") from None
    return path


def load_template(path: str | Path) -> Template:
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: template file not found")
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta_json"]))
            tpl = Template(np.asarray(z["theta_deg"], float), np.asarray(z["phi_deg"], float),
                           np.asarray(z["gain_db"], float), meta)
    except (KeyError, ValueError, OSError) as exc:
        if isinstance(exc, UserError):
            raise
        raise UserError(f"{path}: not a {FORMAT} file ({exc})") from None
    if tpl.meta.get("format") != FORMAT:
        raise UserError(f"{path}: meta.format is {tpl.meta.get('format')!r}, expected {FORMAT!r}")
    return tpl
