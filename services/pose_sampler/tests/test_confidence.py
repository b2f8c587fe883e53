"""The confidence calibrator: the shipped file, its refusals, the fit and the reliability."""

import dataclasses
import json
import math

import numpy as np
import pytest

from rebartie.pose_sampler.calibration import (
    FOLDS,
    NodeRecord,
    _cached_scene,
    cache_path,
    cross_fitted,
    fit_calibration,
    reliability,
    review_bound,
    write_records,
)
from rebartie.pose_sampler.confidence import (
    CALIBRATION_FILE,
    FEATURES,
    CalibrationError,
    ConfidenceCalibration,
    SampleEvidence,
    crop_texture,
    fit_logistic,
    load_calibration,
    pose_features,
)
from rebartie.shared import se3


@pytest.fixture(scope="module")
def shipped():
    return load_calibration()


def evidence_features(rng: np.random.Generator) -> dict[str, float]:
    """Features of a random pose and samples about it, with a frame."""
    pose = se3.random_transform(rng, translation_scale=0.1)
    turns = [se3.make_transform(se3.so3_exp(rng.normal(0, 0.1, 3)), rng.normal(0, 0.002, 3))
               for _ in range(4)]  # fmt: skip
    samples = np.stack([pose @ turn for turn in turns])
    return pose_features(
        SampleEvidence(samples, pose, pose, 0.5, 4, 0.1, 0.01, False, True, 0.002, 900,
                       ("noisy",), 0.75, frame=pose, offset_rad=0.05, tilt_rad=0.02)
    )  # fmt: skip


def test_the_shipped_calibration_loads_and_names_known_features(shipped):
    assert CALIBRATION_FILE.exists()
    assert shipped.features and set(shipped.features) <= set(FEATURES)
    assert 0.0 <= shipped.review_below <= 1.0
    assert shipped.fitted_on["poses"] > shipped.fitted_on["wrong"] > 0


def test_probabilities_lie_in_0_1_and_follow_each_coefficient(shipped):
    rng = np.random.default_rng(0)
    for _ in range(20):
        features = evidence_features(rng)
        assert set(features) == set(FEATURES)
        assert all(math.isfinite(v) for v in features.values())
        p = shipped.probability(features)
        assert 0.0 <= p <= 1.0
        for name, coef in zip(shipped.features, shipped.coef, strict=True):
            more = dict(features, **{name: features[name] + 1.0})
            moved = shipped.probability(more) - p
            assert moved * coef >= 0.0  # monotone: the feature moves p the coefficient's way


def test_probability_is_monotone_in_the_linear_score(shipped):
    rng = np.random.default_rng(1)
    features = [evidence_features(rng) for _ in range(30)]
    logits = np.array([shipped.logit(f) for f in features])
    p = np.array([shipped.probability(f) for f in features])
    order = np.argsort(logits)
    assert np.all(np.diff(p[order]) >= 0.0)


def test_malformed_calibrations_are_refused(tmp_path, shipped):
    content = shipped.to_dict()
    cases = {
        "not json": "{",
        "wrong format": json.dumps({**content, "format": "other"}),
        "wrong version": json.dumps({**content, "version": 99}),
        "missing intercept": json.dumps({k: v for k, v in content.items() if k != "intercept"}),
        "short coef": json.dumps({**content, "coef": content["coef"][:-1]}),
        "unknown feature": json.dumps({**content, "features": ["x", *content["features"][1:]]}),
        "zero scale": json.dumps({**content, "scale": [0.0] * len(content["scale"])}),
        "bound above 1": json.dumps({**content, "review_below": 1.5}),
    }
    for name, text in cases.items():
        path = tmp_path / f"{name.replace(' ', '_')}.json"
        path.write_text(text)
        with pytest.raises(CalibrationError):
            load_calibration(path)
    with pytest.raises(CalibrationError, match="missing from the evidence"):
        shipped.probability({})


def test_a_save_and_load_round_trip_is_exact(tmp_path, shipped):
    path = tmp_path / "calibration.json"
    path.write_text(json.dumps(shipped.to_dict()))
    assert load_calibration(path) == shipped


def test_the_logistic_fit_recovers_a_known_model():
    rng = np.random.default_rng(2)
    x = rng.normal(size=(4000, 2))
    truth = 1.0 / (1.0 + np.exp(-(0.5 + 2.0 * x[:, 0] - 1.0 * x[:, 1])))
    y = (rng.random(4000) < truth).astype(float)
    mean, scale, coef, intercept = fit_logistic(x, y, l2=0.0)
    fitted = ConfidenceCalibration(("agreement", "tilt_deg"), tuple(mean), tuple(scale),
                                   tuple(coef), intercept, 0.5)  # fmt: skip
    p = np.array([fitted.probability({"agreement": a, "tilt_deg": b}) for a, b in x])
    assert np.abs(p - truth).max() < 0.08  # 4000 draws: within a few hundredths
    assert coef[0] > 0 > coef[1]


def test_reliability_of_known_predictions():
    curve = reliability([0.05, 0.05, 0.95, 0.95], [0, 1, 1, 1])
    assert curve.counts[0] == 2 and curve.counts[9] == 2 and curve.counts.sum() == 4
    np.testing.assert_allclose(curve.observed[[0, 9]], [0.5, 1.0])
    np.testing.assert_allclose(curve.ece, (2 * 0.45 + 2 * 0.05) / 4, atol=1e-12)
    np.testing.assert_allclose(curve.brier, (0.05**2 + 0.95**2 + 2 * 0.05**2) / 4, atol=1e-12)


def test_records_are_read_back_from_the_cache(tmp_path):
    features = evidence_features(np.random.default_rng(3))
    del features["review_checks"]  # records cached before it was a feature: from the checks
    record = NodeRecord(
        "real-tof", 36, ["noisy crop"], features, 6.0, 2.0, 6.0, 1.5, 30.0, ["noisy"]
    )
    assert not record.right and record.features["review_checks"] == 1.0
    write_records(cache_path(tmp_path, "real-tof", 36, 0), [record])
    (row,) = _cached_scene(("real-tof", 36, 0, str(tmp_path)))  # no sampler: the cached rows
    assert NodeRecord(**row) == record
    older = {k: v for k, v in row.items() if k not in ("center_mm", "frame_deg", "model_deg")}
    assert np.isnan(NodeRecord(**older).center_mm)  # perception's errors not recorded


def test_crop_texture_measures_the_noise_and_the_pitch_and_moves_with_the_crop():
    rng = np.random.default_rng(21)
    grid = np.stack(np.meshgrid(np.arange(40), np.arange(40)), -1).reshape(-1, 2) * 0.002
    plane = np.column_stack([grid, np.zeros(len(grid))])  # 2 mm pitch
    quiet, quiet_pitch = crop_texture(plane + rng.normal(0, [0, 0, 0.0002], plane.shape))
    loud, _ = crop_texture(plane + rng.normal(0, [0, 0, 0.003], plane.shape))
    # the 12 neighbours' own plane takes up part of the noise: a measure, not sigma itself
    assert quiet < 0.0002 < 0.001 < loud < 0.003
    assert quiet_pitch == pytest.approx(0.002, rel=0.05)
    motion = se3.random_transform(rng, translation_scale=1.0)
    noisy = plane + rng.normal(0, 0.001, plane.shape)
    np.testing.assert_allclose(
        crop_texture(se3.transform_points(motion, noisy)), crop_texture(noisy), atol=1e-9
    )
    assert crop_texture(plane[:5]) == (0.0, 0.0)


def test_the_review_bound_is_chosen_on_out_of_fold_probabilities():
    rng = np.random.default_rng(31)
    base, records = evidence_features(rng), []
    for index in range(10):
        for _ in range(40):
            features = {**base, "agreement": float(rng.random())}
            right = rng.random() < 1 / (1 + math.exp(-3 * (features["agreement"] - 0.3)))
            suite = "real-tof" if index % 2 else "test-8"
            records.append(NodeRecord(suite, index, [], features, 1.0 if right else 9.0, 1.0))
    names = ("agreement", "clearance_mm")
    probability = cross_fitted(records, names, 1.0)
    fold_0 = [i for i, r in enumerate(records) if r.index % FOLDS == 0]
    changed = [dataclasses.replace(r, position_mm=9.0) if r.index % FOLDS == 0 else r
               for r in records]  # fmt: skip
    # a fold's probabilities come from a fit without it: its own outcomes do not move them
    np.testing.assert_array_equal(cross_fitted(changed, names, 1.0)[fold_0], probability[fold_0])
    calibration = fit_calibration(records, {}, 1.0, names)
    assert calibration.review_below == review_bound(records, probability)
    assert round(calibration.review_below, 3) == calibration.review_below  # a 0.001 grid
