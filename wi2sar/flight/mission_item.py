"""One MAVLink mission item (as MISSION_ITEM_INT carries it, lat/lon in degrees), shared by link and exports."""

from __future__ import annotations

from typing import NamedTuple

# MAVLink numbers used in missions
CMD_WAYPOINT, CMD_RTL, CMD_LAND, CMD_TAKEOFF, CMD_CHANGE_SPEED, CMD_RALLY_POINT = 16, 20, 21, 22, 178, 5100
FRAME_GLOBAL, FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT = 0, 3, 6
MISSION_TYPE_MISSION, MISSION_TYPE_FENCE, MISSION_TYPE_RALLY = 0, 1, 2


class MissionItem(NamedTuple):
    seq: int
    frame: int
    command: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    lat_deg: float = 0.0
    lon_deg: float = 0.0
    alt_m: float = 0.0
    current: int = 0
    autocontinue: int = 1
