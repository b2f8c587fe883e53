"""The tying tool a pose is checked with: built-ins, tool.json descriptions, signed distance."""

import json

import numpy as np
import pytest

from rebartie.shared import gun
from rebartie.shared.tool import (
    BUILT_IN_TOOLS,
    ToolError,
    ToolGeometry,
    read_tool_file,
    tool_from,
)


def test_the_bisector_gun_is_the_shipped_gun_point_for_point():
    tool = BUILT_IN_TOOLS["bisector-gun"]
    for spacing in (0.002, 0.004, 0.006):
        np.testing.assert_array_equal(tool.surface_points(spacing), gun.gun_points(spacing))
    assert tool_from(None) == tool


def test_description_round_trips_through_its_dict():
    for tool in BUILT_IN_TOOLS.values():
        again = ToolGeometry.from_dict(json.loads(json.dumps(tool.to_dict())))
        assert again == tool
        np.testing.assert_array_equal(again.surface_points(), tool.surface_points())


def test_saddle_gun_jaws_open_across_the_pose_x():
    points = BUILT_IN_TOOLS["saddle-gun"].surface_points(0.002)
    jaws = points[points[:, 2] > gun.BODY_FRONT_Z_M + 1e-6]  # in front of the body
    # the bisector gun's jaws reach to x = +-51 mm at y = 0; the saddle gun's to y = +-51 mm,
    # 30 mm along -x (their 16 mm width from -38 to -22 mm)
    np.testing.assert_allclose(np.abs(jaws[:, 1]).max(), 0.0545, atol=0.002)
    np.testing.assert_allclose([jaws[:, 0].min(), jaws[:, 0].max()], [-0.038, -0.022], atol=1e-9)


def test_signed_distance_inside_on_and_outside():
    tool = BUILT_IN_TOOLS["bisector-gun"]
    body_middle = [0.0, 0.0, -0.175]  # 25 mm from the body's sides along y
    np.testing.assert_allclose(tool.signed_distance(np.array([body_middle])), [-0.025], atol=1e-12)
    np.testing.assert_allclose(tool.signed_distance(np.array([[0.0, 0.0, -0.065]])), [0.01])
    on_surface = tool.surface_points(0.002)
    assert np.abs(tool.signed_distance(on_surface)).max() < 0.001  # jaws within a millimetre
    rng = np.random.default_rng(0)
    away = rng.uniform(-0.01, 0.01, (50, 3)) + np.array([0.0, 0.0, 0.02])  # the tying point, clear
    assert (tool.signed_distance(away) > 0.005).all()


def test_tool_json_built_in_and_described(tmp_path):
    path = tmp_path / "tool.json"
    path.write_text('{"builtin": "saddle-gun"}')
    assert read_tool_file(path) == BUILT_IN_TOOLS["saddle-gun"]
    path.write_text(
        json.dumps({"name": "long-gun", "body_size_m": [0.07, 0.05, 0.3], "jaw_turn_deg": 90})
    )
    tool = read_tool_file(path)
    assert tool.name == "long-gun" and tool.body_size_m == (0.07, 0.05, 0.3)
    assert tool.jaw_control_xz_m == BUILT_IN_TOOLS["bisector-gun"].jaw_control_xz_m


@pytest.mark.parametrize(
    ("document", "reason"),
    [
        ('{"builtin": "hammer"}', r"field 'builtin': 'hammer' is not a built-in tool"),
        ('{"name": "x", "jaws": 2}', r"unknown field\(s\) \['jaws'\]"),
        ('{"name": "x", "body_size_m": [60, 50, 200]}', r"field 'body_size_m': .* \(mm given\?\)"),
        ('{"name": "x", "body_size_m": [0.06, -0.05, 0.2]}', r"field 'body_size_m': 3 positive"),
        ('{"name": "x", "handle_size_m": "big"}', r"field 'handle_size_m': numbers expected"),
        ('{"name": "Gun A"}', r"field 'name': 'Gun A' is not a tool name"),
        ('{"name": "x", "body_front_z_m": 0.02}', r"field 'body_front_z_m': .* behind"),
        ('{"name": "x", "jaw_control_xz_m": [[0, 0], [1, 1]]}', r"'jaw_control_xz_m': 4 \(x, z\)"),
        (
            '{"name": "x", "jaw_control_xz_m": [[0.03, 0.0], [0.06, 0.0], [0.06, 0.06], '
            "[0.01, 0.05]]}",
            r"the jaws start at z = 0.0 m, in front of the body",
        ),
        ('{"name": "x", "jaw_turn_deg": 400}', r"field 'jaw_turn_deg': 400.0: -180 to 180"),
        ('{"builtin": "saddle-gun", "jaw_offset_m": 0.02}', r"field 'name': a changed saddle"),
        ('["saddle-gun"]', r"expected a JSON object of tool fields"),
        ("{", r"not a readable JSON file"),
    ],
)
def test_tool_json_refused_with_its_reason(tmp_path, document, reason):
    path = tmp_path / "tool.json"
    path.write_text(document)
    with pytest.raises(ToolError, match=reason) as refusal:
        read_tool_file(path)
    assert str(refusal.value).startswith(str(path))


def test_clearance_is_the_third_nearest_signed_distance_floored_at_zero():
    tool = BUILT_IN_TOOLS["bisector-gun"]
    tying_point_side = np.array([[0.0, 0.0, -0.065], [0.0, 0.0, -0.06], [0.0, 0.0, -0.055]])
    np.testing.assert_allclose(tool.clearance_m(tying_point_side), 0.02)  # 10, 15, 20 mm
    in_body = np.array([[0.0, 0.0, -0.175]] * 2)  # two stray returns inside do not collide
    np.testing.assert_allclose(tool.clearance_m(np.concatenate([in_body, tying_point_side])), 0.01)
    assert tool.clearance_m(np.concatenate([in_body] * 2)) == 0.0  # inside: 0, not negative
    assert tool.clearance_m(in_body) == float("inf")  # fewer points than the rank
    with pytest.raises(ValueError, match="rank: at least 1, got 0"):
        tool.clearance_m(tying_point_side, rank=0)
