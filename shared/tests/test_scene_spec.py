"""Scene specs refuse impossible values with messages that name them, and round-trip."""

from __future__ import annotations

import numpy as np
import pytest

from rebartie.shared.scene import SceneSpec, SceneSpecError
from rebartie.shared.se3 import random_transform


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"rows": 0}, "rows"),
        ({"diameter_m": 0.1}, "diameter_m"),
        ({"spacing_m": 0.03}, "spacing_m"),
        ({"layers": 2, "layer_gap_m": 0.04}, "layer_gap_m"),
        ({"noise_std_m": -0.001}, "noise_std_m"),
        ({"fov_deg": 5.0}, "fov_deg"),
        ({"transform": np.diag([1.0, 1.0, -1.0, 1.0])}, "rigid"),
    ],
)
def test_bad_values_are_refused(fields, message):
    with pytest.raises(SceneSpecError, match=message):
        SceneSpec(**fields)


def test_spec_round_trips_through_a_dict():
    transform = random_transform(np.random.default_rng(0))
    spec = SceneSpec(rows=3, columns=2, layers=2, seed=9, transform=transform, tilt_deg=(1, 2, 3))
    again = SceneSpec.from_dict(spec.to_dict())
    assert again == spec
    np.testing.assert_allclose(again.transform_matrix(), transform, atol=1e-15)
    assert spec.node_count == 12 and spec.layout == "space"


def test_unknown_keys_are_refused():
    with pytest.raises(SceneSpecError, match="colour"):
        SceneSpec.from_dict({"colour": "red"})
