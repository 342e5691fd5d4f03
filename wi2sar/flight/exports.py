"""Survey exports and imports: MAVLink mission items, QGroundControl ``.plan``, GeoJSON, KML; area polygons.

Mission layout (ArduPilot): item 0 = home (ignored by the autopilot), 1 = NAV_TAKEOFF, 2 = DO_CHANGE_SPEED,
then one NAV_WAYPOINT per leg end (frame 3, relative altitude), last = NAV_RETURN_TO_LAUNCH.
"""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from wi2sar.errors import UserError
from wi2sar.flight.mission_item import (
    CMD_CHANGE_SPEED,
    CMD_RTL,
    CMD_TAKEOFF,
    CMD_WAYPOINT,
    FRAME_GLOBAL,
    FRAME_GLOBAL_RELATIVE_ALT,
    MissionItem,
)

__all__ = ["MissionItem", "mission_items", "write_plan", "read_plan", "read_polygon", "to_qgc_plan",
           "to_geojson", "to_kml"]


def mission_items(plan, takeoff: bool = True, rtl: bool = True) -> list[MissionItem]:
    """The survey as a MAVLink mission (see the module docstring)."""
    items = [MissionItem(0, FRAME_GLOBAL, CMD_WAYPOINT, 0, 0, 0, 0, plan.home_lat_deg, plan.home_lon_deg, 0.0)]
    if takeoff:
        items.append(MissionItem(len(items), FRAME_GLOBAL_RELATIVE_ALT, CMD_TAKEOFF, 0, 0, 0, 0, 0.0, 0.0, plan.alt_m))
    items.append(MissionItem(len(items), FRAME_GLOBAL_RELATIVE_ALT, CMD_CHANGE_SPEED, 1.0, plan.speed_ms, -1.0, 0))
    for lat, lon, alt in plan.waypoints_lla:
        items.append(MissionItem(len(items), FRAME_GLOBAL_RELATIVE_ALT, CMD_WAYPOINT, 0, 0, 0, 0, float(lat),
                                 float(lon), float(alt)))
    if rtl:
        items.append(MissionItem(len(items), FRAME_GLOBAL_RELATIVE_ALT, CMD_RTL))
    return items


def to_qgc_plan(plan) -> dict:
    """QGroundControl plan file (version 1; mission version 2; ArduPilot multicopter)."""
    items = mission_items(plan)
    qitems = []
    for it in items[1:]:
        qitems.append({
            "type": "SimpleItem", "autoContinue": True, "command": it.command, "doJumpId": it.seq,
            "frame": it.frame, "params": [it.param1, it.param2, it.param3, it.param4, it.lat_deg, it.lon_deg,
                                          it.alt_m],
            "AMSLAltAboveTerrain": None, "Altitude": it.alt_m, "AltitudeMode": 1,
        })
    return {
        "fileType": "Plan", "version": 1, "groundStation": "wi2sar",
        "mission": {"version": 2, "firmwareType": 3, "vehicleType": 2, "cruiseSpeed": plan.speed_ms,
                    "hoverSpeed": plan.speed_ms, "plannedHomePosition": [plan.home_lat_deg, plan.home_lon_deg, 0.0],
                    "items": qitems},
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "rallyPoints": {"points": [], "version": 2},
    }


def to_geojson(plan) -> dict:
    area = [[lo, la] for lo, la in plan.area_lonlat]
    area.append(area[0])
    track = [[float(lon), float(lat), float(alt)] for lat, lon, alt in plan.waypoints_lla]
    props = plan.summary()
    return {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"name": "search area"}, "geometry": {"type": "Polygon",
                                                                              "coordinates": [area]}},
        {"type": "Feature", "properties": {"name": "survey track", **props},
         "geometry": {"type": "LineString", "coordinates": track}},
    ]}


def to_kml(plan) -> str:
    ns = "http://www.opengis.net/kml/2.2"
    ET.register_namespace("", ns)
    kml = ET.Element(f"{{{ns}}}kml")
    doc = ET.SubElement(kml, f"{{{ns}}}Document")
    ET.SubElement(doc, f"{{{ns}}}name").text = "wi2sar survey"
    area = [*plan.area_lonlat, plan.area_lonlat[0]]
    pm = ET.SubElement(doc, f"{{{ns}}}Placemark")
    ET.SubElement(pm, f"{{{ns}}}name").text = "search area"
    poly = ET.SubElement(pm, f"{{{ns}}}Polygon")
    ring = ET.SubElement(ET.SubElement(poly, f"{{{ns}}}outerBoundaryIs"), f"{{{ns}}}LinearRing")
    ET.SubElement(ring, f"{{{ns}}}coordinates").text = " ".join(f"{lo:.8f},{la:.8f},0" for lo, la in area)
    pm = ET.SubElement(doc, f"{{{ns}}}Placemark")
    ET.SubElement(pm, f"{{{ns}}}name").text = "survey track"
    s = plan.summary()
    ET.SubElement(pm, f"{{{ns}}}description").text = (
        f"{s['legs']} legs, {s['length_m']} m, {s['duration_s']} s, spacing {s['spacing_m']} m, "
        f"alt {s['alt_m']} m, speed {s['speed_ms']} m/s")
    ls = ET.SubElement(pm, f"{{{ns}}}LineString")
    ET.SubElement(ls, f"{{{ns}}}altitudeMode").text = "relativeToGround"
    ET.SubElement(ls, f"{{{ns}}}coordinates").text = " ".join(
        f"{lon:.8f},{lat:.8f},{alt:.1f}" for lat, lon, alt in plan.waypoints_lla)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(kml, encoding="unicode") + "\n"


def plot_plan(plan, path: str | Path) -> None:
    """Map picture of the plan: area, legs, flight order, home, and the swath each leg hears."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = plan.summary()
    fig, ax = plt.subplots(figsize=(7, 7))
    a = np.vstack([plan.area_ne_m, plan.area_ne_m[:1]])
    ax.fill(a[:, 1], a[:, 0], color="#dde8d0", label="search area")
    r = plan.detection.get("idle", {}).get("horizontal_range_m") if plan.detection else None
    w = plan.waypoints_ne_m
    if r:  # ground footprint within the horizontal reliable range of the legs
        from shapely.geometry import LineString
        from shapely.ops import unary_union

        swath = unary_union([LineString(leg).buffer(r) for leg in plan.legs_ne_m])
        for g in getattr(swath, "geoms", [swath]):
            x, y = g.exterior.xy
            ax.fill(y, x, color="#9ecae1", alpha=0.35, lw=0, zorder=1)
        ax.plot([], [], color="#9ecae1", lw=6, alpha=0.6, label=f"within reliable range ({r:.0f} m)")
    ax.plot(w[:, 1], w[:, 0], "-o", color="#08519c", ms=3, lw=1.5, label="survey track", zorder=2)
    hn, he, _ = plan.frame.to_ned(plan.home_lat_deg, plan.home_lon_deg, 0.0)
    ax.plot([he], [hn], "k^", ms=9, label="home")
    ax.annotate("start", (w[0, 1], w[0, 0]), textcoords="offset points", xytext=(5, 5))
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    det = s["detection_probability_per_pass"]
    ax.set_title(f"{s['legs']} legs, {s['length_m']:.0f} m, ~{s['duration_s'] / 60:.1f} min at "
                 f"{s['speed_ms']:.1f} m/s, spacing {s['spacing_m']:.0f} m\n"
                 "P(detect/pass) " + ", ".join(f"{k} {v['mean']:.2f}" for k, v in det.items()), fontsize=9)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_plan(path: str | Path, plan) -> Path:
    """Write by suffix: ``.plan`` (QGC), ``.geojson``/``.json`` (GeoJSON), ``.kml``, ``.png`` (map picture)."""
    path = Path(path)
    suf = path.suffix.lower()
    if suf == ".plan":
        text = json.dumps(to_qgc_plan(plan), indent=2)
    elif suf in (".geojson", ".json"):
        text = json.dumps(to_geojson(plan), indent=2)
    elif suf == ".kml":
        text = to_kml(plan)
    elif suf == ".png":
        path.parent.mkdir(parents=True, exist_ok=True)
        plot_plan(plan, path)
        return path
    else:
        raise UserError(f"{path}: --out: expected a .plan, .geojson, .kml or .png file name")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text + ("" if text.endswith("\n") else "\n"))
    return path


def read_plan(path: str | Path) -> list[MissionItem]:
    """Mission items from a QGC ``.plan`` (SimpleItems; home from plannedHomePosition) or a QGC WPL 110
    ``.waypoints`` text file. Item 0 is home."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: plan file not found")
    text = path.read_text()
    if text.startswith("QGC WPL"):
        items = []
        for i, line in enumerate(text.splitlines()[1:], start=2):
            if not line.strip():
                continue
            f = line.split("\t")
            if len(f) < 12:
                raise UserError(f"{path}: line {i}: expected 12 tab-separated fields")
            try:
                items.append(MissionItem(int(f[0]), int(f[2]), int(f[3]), *map(float, f[4:8]), float(f[8]),
                                         float(f[9]), float(f[10]), int(f[1]), int(f[11])))
            except ValueError:
                raise UserError(f"{path}: line {i}: expected numbers") from None
        return items
    try:
        data = json.loads(text)
        mission = data["mission"]
        home = mission["plannedHomePosition"]
        qitems = mission["items"]
    except (json.JSONDecodeError, KeyError, TypeError):
        raise UserError(f"{path}: expected a QGroundControl .plan (JSON with mission.items and "
                        "mission.plannedHomePosition)") from None
    items = [MissionItem(0, FRAME_GLOBAL, CMD_WAYPOINT, 0, 0, 0, 0, float(home[0]), float(home[1]),
                         float(home[2] or 0.0))]
    for k, q in enumerate(qitems):
        if q.get("type") != "SimpleItem":
            raise UserError(f"{path}: mission.items[{k}]: expected a SimpleItem (got {q.get('type')!r}); "
                            "convert complex survey items to waypoints in QGC first")
        try:
            # QGC writes NaN ("unset", e.g. yaw) as null: keep NaN for params 1-4, 0 for lat/lon/alt
            p = [(math.nan if i < 4 else 0.0) if v is None else float(v) for i, v in enumerate(q["params"])]
            if len(p) != 7:
                raise IndexError
            items.append(MissionItem(len(items), int(q["frame"]), int(q["command"]), *p[:4], p[4], p[5], p[6],
                                     0, int(bool(q.get("autoContinue", True)))))
        except (KeyError, ValueError, TypeError, IndexError):
            raise UserError(f"{path}: mission.items[{k}]: expected command, frame and 7 params") from None
    return items


def read_polygon(path: str | Path) -> list[tuple[float, float]]:
    """The first polygon's outer ring in a GeoJSON or KML file, as [(lon_deg, lat_deg), ...] (not closed)."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: --polygon: file not found")
    text = path.read_text()
    if path.suffix.lower() == ".kml" or text.lstrip().startswith("<"):
        ring = _kml_ring(path, text)
    else:
        ring = _geojson_ring(path, text)
    pts = [(float(p[0]), float(p[1])) for p in ring]
    if len(pts) > 1 and pts[0] == pts[-1]:
        pts = pts[:-1]
    if len(pts) < 3:
        raise UserError(f"{path}: polygon has {len(pts)} vertices; expected at least 3")
    for lo, la in pts:
        if not (-180 <= lo <= 180 and -90 <= la <= 90):
            raise UserError(f"{path}: polygon vertex ({lo}, {la}) is not a (lon, lat) in degrees")
    return pts


def _geojson_ring(path: Path, text: str):
    try:
        g = json.loads(text)
    except json.JSONDecodeError as exc:
        raise UserError(f"{path}: not valid GeoJSON ({exc.msg})") from None

    def find(obj):
        if not isinstance(obj, dict):
            return None
        t = obj.get("type")
        if t == "FeatureCollection":
            for f in obj.get("features", []):
                r = find(f)
                if r is not None:
                    return r
        elif t == "Feature":
            return find(obj.get("geometry"))
        elif t == "Polygon":
            return obj["coordinates"][0]
        elif t == "MultiPolygon":
            return obj["coordinates"][0][0]
        return None

    try:
        ring = find(g)
    except (KeyError, IndexError, TypeError):
        ring = None
    if ring is None:
        raise UserError(f"{path}: expected a GeoJSON Polygon (or a Feature/FeatureCollection with one)")
    return ring


def _kml_ring(path: Path, text: str):
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise UserError(f"{path}: not valid KML ({exc})") from None
    for el in root.iter():
        if el.tag.endswith("Polygon"):
            for c in el.iter():
                if c.tag.endswith("coordinates") and c.text:
                    try:
                        return [tuple(map(float, tok.split(",")[:2])) for tok in c.text.split()]
                    except ValueError:
                        raise UserError(f"{path}: Polygon coordinates: expected lon,lat[,alt] tuples") from None
    raise UserError(f"{path}: expected a KML Placemark with a Polygon")
