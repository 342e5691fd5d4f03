"""Boustrophedon (lawnmower) coverage of a polygon in local metres (shapely geometry).

Legs run along ``sweep_deg`` (bearing, clockwise from north; default: the polygon's longest edge) at
perpendicular offsets ``s/2, 3s/2, ...`` with ``s = extent / ceil(extent / spacing) <= spacing``. Each leg
spans the along-track extent of the polygon inside its own band ``offset +- s/2`` (not just the centre
line's chord), so every point of the area is within ``s/2 <= spacing/2`` of a leg, convex or not.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from shapely.geometry import LineString, Point, Polygon, box
from shapely.ops import unary_union


class Coverage(NamedTuple):
    legs_ne_m: np.ndarray  # (L, 2, 2): leg l from legs[l, 0] to legs[l, 1], (north, east) metres
    path_ne_m: np.ndarray  # (P, 2): waypoints in flight order (leg ends)
    spacing_m: float  # the actual leg spacing (<= requested)
    sweep_deg: float  # leg bearing, clockwise from north


def _longest_edge_bearing_deg(poly: Polygon) -> float:
    xy = np.asarray(poly.exterior.coords)  # (north, east)
    d = np.diff(xy, axis=0)
    i = int(np.argmax(np.hypot(d[:, 0], d[:, 1])))
    return math.degrees(math.atan2(d[i, 1], d[i, 0])) % 180.0


def lawnmower(polygon_ne_m, spacing_m: float, sweep_deg: float | None = None,
              start: str = "near") -> Coverage:
    """Legs covering ``polygon_ne_m`` ((K, 2) north/east vertices) with spacing <= spacing_m."""
    poly = Polygon(polygon_ne_m)
    if not poly.is_valid or poly.area <= 0:
        poly = poly.buffer(0)
        if poly.area <= 0:
            raise ValueError("coverage: the area polygon is empty or degenerate")
    if spacing_m <= 0:
        raise ValueError("coverage: spacing must be > 0")
    sweep = _longest_edge_bearing_deg(poly) if sweep_deg is None else float(sweep_deg) % 180.0
    a = math.radians(sweep)
    t_hat = np.array([math.cos(a), math.sin(a)])  # along-track unit (north, east)
    c_hat = np.array([-math.sin(a), math.cos(a)])  # cross-track unit
    xy = np.asarray(poly.exterior.coords)
    # rotate into (along, cross)
    rot = np.stack([t_hat, c_hat])  # (2, 2): rows = axes

    def to_ac(p):
        return np.asarray(p) @ rot.T

    ac_poly = Polygon(to_ac(xy), [to_ac(np.asarray(r.coords)) for r in poly.interiors])
    amin, cmin, amax, cmax = ac_poly.bounds
    extent = cmax - cmin
    n = max(1, math.ceil(extent / spacing_m - 1e-9))
    s = extent / n
    legs = []
    for k in range(n):
        c = cmin + (k + 0.5) * s
        band = box(amin - 1.0, c - s / 2 - 1e-9, amax + 1.0, c + s / 2 + 1e-9)
        piece = ac_poly.intersection(band)
        if piece.is_empty:
            continue
        a0, _, a1, _ = piece.bounds
        legs.append(((a0, c), (a1, c)))
    # boustrophedon order: alternate direction
    ordered = []
    for k, (p0, p1) in enumerate(legs):
        ordered.append((p0, p1) if k % 2 == 0 else (p1, p0))
    legs_ac = np.asarray(ordered, float)  # (L, 2, 2) in (along, cross)
    legs_ne = legs_ac @ rot  # back to (north, east)
    if start == "near" and len(legs_ne) > 1:
        # start at the leg end nearest the origin (the LKP / home), reversing order/direction if needed
        cands = [legs_ne[0, 0], legs_ne[0, 1], legs_ne[-1, 0], legs_ne[-1, 1]]
        best = int(np.argmin([np.hypot(*c) for c in cands]))
        if best in (2, 3):
            legs_ne = legs_ne[::-1]
        if best in (1, 3):
            legs_ne = legs_ne[:, ::-1]
    path = legs_ne.reshape(-1, 2)
    return Coverage(legs_ne, path, float(s), float(sweep))


def max_gap_m(polygon_ne_m, legs_ne_m: np.ndarray, n_samples: int = 4000, seed: int = 0) -> float:
    """Largest distance from sampled points of the polygon (and its boundary) to the nearest leg (metres)."""
    poly = Polygon(polygon_ne_m)
    rng = np.random.default_rng(seed)
    minx, miny, maxx, maxy = poly.bounds
    pts = []
    while len(pts) < n_samples:
        cand = rng.uniform([minx, miny], [maxx, maxy], size=(n_samples, 2))
        pts.extend(p for p in cand if poly.covers(Point(p)))
    boundary = [poly.exterior.interpolate(f, normalized=True) for f in np.linspace(0, 1, 400)]
    pts = list(pts[:n_samples]) + [(b.x, b.y) for b in boundary]
    lines = unary_union([LineString(leg) for leg in legs_ne_m])
    return float(max(lines.distance(Point(p)) for p in pts))
