"""The tying tool a pose is checked with: a built-in gun or the user's own (`tool.json`).

A tool is described in the tying-pose frame (`rebartie.shared.gun`: origin the tying point,
+z the approach, x the pose's x, the body at z < 0) by a body box, a handle box hanging
from the body's rear along -y, and a pair of jaws: two strips of rectangular section
(`jaw_width_m` across their plane, `jaw_thickness_m` in it) along a cubic Bezier
centerline (`jaw_control_xz_m`, four (x, z) points, from the body to the tip, mirrored to
-x) drawn in the pose's x-z plane, then moved `jaw_offset_m` along the pose's y and turned
by `jaw_turn_deg` about z. Built in:

- `bisector-gun`: `rebartie.shared.gun`, the jaws in the x-z plane: with x on the bars'
  bisector they reach round the crossing between the bars;
- `saddle-gun`: the same body and jaws turned a quarter turn, so they open across the bar
  the pose's x runs along, and moved 30 mm along -x, beside the bar that crosses it: a
  saddle tie's jaws straddle one bar next to the crossing (their 16 mm width from 22 to
  38 mm off the crossing bar's axis: 6 mm of air beside a 32 mm bar).

`read_tool_file` reads a demonstrations folder's `tool.json`: `{"builtin": "saddle-gun"}`,
or a description, starting from a built-in's values where `builtin` is given:

    {"name": "my-gun", "builtin": "bisector-gun", "jaw_turn_deg": 90.0,
     "jaw_offset_m": 0.028, "body_size_m": [0.07, 0.05, 0.22]}

Any field missing takes the bisector gun's value; an unknown field, a bad value or a
tool whose jaws do not start at the body is refused with a `ToolError` naming the file
and the field.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from rebartie.shared import gun
from rebartie.shared.errors import RebartieError

DEFAULT_TOOL = "bisector-gun"
TOOL_FILE = "tool.json"
NAME_PATTERN = re.compile(r"^[a-z0-9][a-z0-9_.-]{0,63}$")
MAX_TOOL_M = 0.6  # no part of a handheld tying gun is this far from the tying point
DISTANCE_STATION_M = 0.001  # jaw sections this far apart for the signed distance


class ToolError(RebartieError, ValueError):
    """A tool description that cannot be used: the message names the field and why."""


def _triple(values) -> tuple[float, ...]:
    return tuple(float(v) for v in values)


@dataclass(frozen=True)
class ToolGeometry:
    """A tying tool in the tying-pose frame (metres; see the module docstring)."""

    name: str = DEFAULT_TOOL
    body_size_m: tuple[float, ...] = _triple(gun.BODY_SIZE_M)
    body_front_z_m: float = gun.BODY_FRONT_Z_M
    handle_size_m: tuple[float, ...] = _triple(gun.HANDLE_SIZE_M)
    jaw_control_xz_m: tuple[tuple[float, ...], ...] = tuple(
        _triple(p) for p in gun.JAW_CONTROL_XZ_M
    )
    jaw_width_m: float = gun.JAW_WIDTH_M
    jaw_thickness_m: float = gun.JAW_THICKNESS_M
    jaw_turn_deg: float = 0.0
    jaw_offset_m: float = 0.0
    _jaws: tuple = field(default=(), init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _check_tool(self)
        stations, tangents = gun.jaw_stations(DISTANCE_STATION_M, self.control())
        object.__setattr__(self, "_jaws", (stations, tangents, cKDTree(stations)))

    def control(self) -> np.ndarray:
        """The +x jaw's centerline control points `(4, 2)` (x, z), in the jaws' plane."""
        return np.array(self.jaw_control_xz_m, dtype=np.float64)

    def jaw_rotation(self) -> np.ndarray:
        """The turn `(3, 3)` about z that takes the jaws' plane onto the tool's."""
        angle = math.radians(self.jaw_turn_deg)
        c, s = math.cos(angle), math.sin(angle)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def _moves_jaws(self) -> bool:
        return self.jaw_turn_deg != 0.0 or self.jaw_offset_m != 0.0

    def boxes(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Center `(3,)` and size `(3,)` of the body and the handle."""
        return gun.gun_boxes(
            np.array(self.body_size_m), self.body_front_z_m, np.array(self.handle_size_m)
        )

    def surface_points(self, spacing_m: float = 0.004) -> np.ndarray:
        """The tool as points `(M, 3)`: jaws at `spacing_m`, the body and handle coarser
        (for the bisector gun exactly `gun.gun_points`)."""
        jaws = gun.jaw_points(spacing_m, self.control(), self.jaw_width_m, self.jaw_thickness_m)
        if self._moves_jaws():
            jaws = (jaws + np.array([0.0, self.jaw_offset_m, 0.0])) @ self.jaw_rotation().T
        body_spacing = gun.BODY_SPACING_FACTOR * spacing_m
        boxes = [gun.box_surface_points(c, s, body_spacing) for c, s in self.boxes()]
        return np.concatenate([jaws, *boxes])

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (m) `(N,)` of points `(N, 3)` (tool frame) to the tool's solid:
        negative inside. Exact for the boxes; for the jaws within about half a millimetre
        (their section at the nearest of centerline stations DISTANCE_STATION_M apart)."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        distances = [_box_distance(points, c, s) for c, s in self.boxes()]
        in_jaws = points @ self.jaw_rotation() - [0.0, self.jaw_offset_m, 0.0]
        for side in (1.0, -1.0):
            distances.append(self._jaw_distance(in_jaws * [side, 1.0, 1.0]))
        return np.min(np.stack(distances), axis=0)

    def clearance_m(self, points: np.ndarray, rank: int = 3) -> float:
        """How far (m) the tool clears points `(N, 3)` (tool frame): the `rank`-th smallest
        signed distance to its solid (a few stray returns do not collide), 0 where that many
        lie inside; inf with fewer than `rank` points."""
        if rank < 1:
            raise ValueError(f"rank: at least 1, got {rank}")
        if len(points) < rank:
            return math.inf
        distances = self.signed_distance(points)
        return max(float(np.partition(distances, rank - 1)[rank - 1]), 0.0)

    def _jaw_distance(self, local: np.ndarray) -> np.ndarray:
        """Signed distance `(N,)` to the +x jaw of points `(N, 3)` in the jaws' frame."""
        stations, tangents, tree = self._jaws
        _, nearest = tree.query(local[:, [0, 2]])
        offset = local[:, [0, 2]] - stations[nearest]
        tangent = tangents[nearest]
        along = np.einsum("ij,ij->i", offset, tangent)
        across = offset[:, 0] * tangent[:, 1] - offset[:, 1] * tangent[:, 0]
        half = np.stack(
            [
                np.abs(along) - DISTANCE_STATION_M / 2,
                np.abs(across) - self.jaw_thickness_m / 2,
                np.abs(local[:, 1]) - self.jaw_width_m / 2,
            ],
            axis=1,
        )
        return _box_signed(half)

    def reach_m(self) -> float:
        """The farthest (m) any part of the tool is from the tying point."""
        return float(np.linalg.norm(self.surface_points(0.01), axis=1).max())

    def to_dict(self) -> dict:
        """The tool's description as JSON-ready values (a checkpoint's `sampling.tool`)."""
        return {f.name: _plain(getattr(self, f.name)) for f in fields(self) if f.init}

    @classmethod
    def from_dict(cls, data: dict, where: str = "tool") -> ToolGeometry:
        """A tool from `to_dict` or a `tool.json` document (module docstring); ToolError
        naming `where` and the field."""
        if not isinstance(data, dict):
            raise ToolError(f"{where}: expected a JSON object of tool fields")
        known = {f.name for f in fields(cls) if f.init}
        unknown = sorted(set(data) - known - {"builtin"})
        if unknown:
            raise ToolError(f"{where}: unknown field(s) {unknown}; known: builtin, {sorted(known)}")
        base = ToolGeometry()
        if "builtin" in data:
            name = data["builtin"]
            if name not in BUILT_IN_TOOLS:
                raise ToolError(
                    f"{where}: field 'builtin': {name!r} is not a built-in tool "
                    f"({', '.join(BUILT_IN_TOOLS)})"
                )
            base = BUILT_IN_TOOLS[name]
        values = {key: value for key, value in data.items() if key != "builtin"}
        if "builtin" in data and "name" not in values and len(values) > 0:
            raise ToolError(
                f"{where}: field 'name': a changed {data['builtin']} needs a name of its own"
            )
        try:
            return dataclasses.replace(base, **_parsed(values, where))
        except ToolError as error:
            raise ToolError(f"{where}: {error}") from None


def _plain(value):
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return value


def _parsed(values: dict, where: str) -> dict:
    """The fields of a tool document as the dataclass takes them; ToolError if not numbers."""
    parsed = {}
    for key, value in values.items():
        if key == "name":
            parsed[key] = value
            continue
        try:
            array = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise ToolError(f"{where}: field {key!r}: numbers expected, got {value!r}") from None
        if array.ndim == 0:
            parsed[key] = float(array)
        elif array.ndim == 1:
            parsed[key] = tuple(array.tolist())
        else:
            parsed[key] = tuple(tuple(np.ravel(row).tolist()) for row in array)
    return parsed


def _check_tool(tool: ToolGeometry) -> None:
    """ToolError naming the first field of `tool` that is not usable."""
    if not isinstance(tool.name, str) or not NAME_PATTERN.match(tool.name):
        raise ToolError(
            f"field 'name': {tool.name!r} is not a tool name (lower-case letters, digits, "
            "'-', '_', '.'; at most 64)"
        )
    for name in ("body_size_m", "handle_size_m"):
        size = np.asarray(getattr(tool, name), dtype=np.float64)
        if size.shape != (3,) or not np.isfinite(size).all() or (size <= 0).any():
            raise ToolError(f"field {name!r}: 3 positive sizes (x, y, z) expected, got {size}")
        if (size > MAX_TOOL_M).any():
            raise ToolError(f"field {name!r}: {size.tolist()} m: over {MAX_TOOL_M} m (mm given?)")
    if not -MAX_TOOL_M < tool.body_front_z_m < 0:
        raise ToolError(
            f"field 'body_front_z_m': {tool.body_front_z_m} m: the body's front face lies "
            f"behind the tying point, at -{MAX_TOOL_M} to 0 m"
        )
    control = np.asarray(tool.jaw_control_xz_m, dtype=np.float64)
    if control.shape != (4, 2) or not np.isfinite(control).all():
        raise ToolError(f"field 'jaw_control_xz_m': 4 (x, z) points expected, got {control}")
    if np.abs(control).max() > MAX_TOOL_M:
        raise ToolError(f"field 'jaw_control_xz_m': a point over {MAX_TOOL_M} m off (mm given?)")
    for name in ("jaw_width_m", "jaw_thickness_m"):
        value = getattr(tool, name)
        if not 0 < value <= 0.05:
            raise ToolError(f"field {name!r}: {value} m: 0 to 0.05 m expected")
    if not -180.0 <= tool.jaw_turn_deg <= 180.0:
        raise ToolError(f"field 'jaw_turn_deg': {tool.jaw_turn_deg}: -180 to 180 degrees")
    if not abs(tool.jaw_offset_m) <= 0.1:
        raise ToolError(f"field 'jaw_offset_m': {tool.jaw_offset_m} m: -0.1 to 0.1 m expected")
    if not control[0, 1] <= tool.body_front_z_m + 0.01:
        raise ToolError(
            f"field 'jaw_control_xz_m': the jaws start at z = {control[0, 1]} m, in front of "
            f"the body's front face (body_front_z_m {tool.body_front_z_m}): they must grow "
            "out of the body"
        )


def _box_signed(half: np.ndarray) -> np.ndarray:
    """Signed distance `(N,)` from the per-axis excess `(N, 3)` over a box's half sizes."""
    outside = np.linalg.norm(np.maximum(half, 0.0), axis=1)
    return outside + np.minimum(half.max(axis=1), 0.0)


def _box_distance(points: np.ndarray, center: np.ndarray, size: np.ndarray) -> np.ndarray:
    """Signed distance `(N,)` of points `(N, 3)` to an axis-aligned box."""
    return _box_signed(np.abs(points - center) - np.asarray(size) / 2)


BUILT_IN_TOOLS: dict[str, ToolGeometry] = {
    "bisector-gun": ToolGeometry(),
    "saddle-gun": ToolGeometry(name="saddle-gun", jaw_turn_deg=90.0, jaw_offset_m=0.03),
}


def tool_from(description: dict | None) -> ToolGeometry:
    """The tool of a checkpoint's `sampling.tool` (None: the bisector gun)."""
    if description is None:
        return BUILT_IN_TOOLS[DEFAULT_TOOL]
    return ToolGeometry.from_dict(description)


def read_tool_file(path: str | Path) -> ToolGeometry:
    """The tool described by a `tool.json` file; ToolError naming the file and the field."""
    path = Path(path)
    try:
        document = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ToolError(f"{path}: not a readable JSON file ({error})") from None
    return ToolGeometry.from_dict(document, str(path))
