"""modeswitch.completion: the paper's completion probabilities, error curves and their files."""

import json

import numpy as np
import pytest

from modeswitch.completion import (
    CompletionModel,
    CompletionParameterError,
    ErrorCurve,
    IntentCalibration,
    autonomous_success,
    error_detection_failure_rate,
    overall_success,
    teleoperation_success,
)
from modeswitch.errors import DataError, ModeswitchError


def intent_curve() -> ErrorCurve:
    return ErrorCurve(
        "eps_c", [10, 50, 100], [0.5, 0.1, 0.02], [0.1, 0.05, 0.01], source="unit test"
    )


def trajectory_curve() -> ErrorCurve:
    return ErrorCurve("eps_t", [50, 90], [0.2, 0.04], mapping="rrmse")


def test_teleoperation_success_by_hand():
    assert teleoperation_success(1e-5, 1e-5, 0.85) == pytest.approx(0.849983000085, rel=1e-12)
    assert teleoperation_success(0.1, 0.2, 0.5) == pytest.approx(0.9 * 0.8 * 0.5)


def test_autonomous_success_by_hand():
    assert autonomous_success(0.2, 0.25, 0.1) == pytest.approx((0.8 + 0.2 * 0.75) * 0.9)
    assert autonomous_success(0.3, 1.0, 0.1) == pytest.approx(0.7 * 0.9)  # detection never works
    assert autonomous_success(0.3, 0.0, 0.1) == pytest.approx(0.9)  # every wrong switch caught


def test_overall_success_by_hand():
    assert overall_success(0.7, 0.85, 0.855) == pytest.approx(0.7 * 0.85 + 0.3 * 0.855)
    assert overall_success(1.0, 0.85, 0.2) == pytest.approx(0.85)
    assert overall_success(0.0, 0.85, 0.2) == pytest.approx(0.2)


def test_overall_success_lies_between_the_two_modes():
    rng = np.random.default_rng(0)
    p_tele, p_mu, p_sigma = rng.random((3, 1000))
    p_o = overall_success(p_tele, p_mu, p_sigma)
    assert np.all(p_o >= np.minimum(p_mu, p_sigma) - 1e-15)
    assert np.all(p_o <= np.maximum(p_mu, p_sigma) + 1e-15)
    sigma = autonomous_success(*rng.random((3, 1000)))
    assert np.all((sigma >= 0) & (sigma <= 1))


def test_probabilities_broadcast():
    out = teleoperation_success(np.array([0.0, 0.1]), np.array([[0.0], [0.2], [0.5]]), 0.9)
    assert out.shape == (3, 2)
    assert out[1, 1] == pytest.approx(0.9 * 0.8 * 0.9)
    assert np.shape(overall_success(0.5, 0.5, 0.5)) == ()


@pytest.mark.parametrize(
    ("call", "name"),
    [
        (lambda: teleoperation_success(-0.1, 0.0, 0.9), "eps_q"),
        (lambda: teleoperation_success(0.0, 1.1, 0.9), "eps_d"),
        (lambda: teleoperation_success(0.0, 0.0, [0.5, np.nan]), "rho"),
        (lambda: autonomous_success(2.0, 0.0, 0.0), "eps_c"),
        (lambda: autonomous_success(0.0, -1.0, 0.0), "eps_f"),
        (lambda: autonomous_success(0.0, 0.0, 1.5), "eps_t"),
        (lambda: overall_success(1.5, 0.5, 0.5), "p_tele"),
        (lambda: overall_success(0.5, "x", 0.5), "p_mu"),
        (lambda: overall_success(0.5, 0.5, -0.5), "p_sigma"),
        (lambda: intent_curve()(1.2), "observation_fraction"),
        (lambda: CompletionModel(intent_curve(), trajectory_curve(), eps_f=1.5), "eps_f"),
        (lambda: CompletionModel(intent_curve(), trajectory_curve(), 0.1, rho=2), "rho"),
        (lambda: CompletionModel(trajectory_curve(), trajectory_curve(), 0.1), "eps_c"),
        (
            lambda: CompletionModel(intent_curve(), trajectory_curve(), 0.1).success_probability(
                0.5, -0.1
            ),
            "switch_fraction",
        ),
    ],
)
def test_invalid_probabilities_name_the_parameter(call, name):
    with pytest.raises(CompletionParameterError, match=name) as caught:
        call()
    assert isinstance(caught.value, ValueError) and isinstance(caught.value, ModeswitchError)


def test_curve_interpolates_linearly_and_clamps_at_the_ends():
    curve = intent_curve()
    assert curve(0.5) == pytest.approx(0.1)
    assert curve(0.3) == pytest.approx(0.3)  # halfway between 0.5 at 10 % and 0.1 at 50 %
    assert curve(0.75) == pytest.approx(0.06)
    assert curve(0.0) == pytest.approx(0.5)  # below the first point: clamped
    assert curve(0.05) == pytest.approx(0.5)
    np.testing.assert_allclose(curve(np.array([[0.1], [1.0]])), [[0.5], [0.02]])
    assert curve.std_at(0.3) == pytest.approx(0.075)
    late = trajectory_curve()
    assert late(1.0) == pytest.approx(0.04)  # above the last point (90 %): clamped
    with pytest.raises(CompletionParameterError, match="error_std"):
        late.std_at(0.5)


def test_curve_json_round_trip(tmp_path):
    for curve in (intent_curve(), trajectory_curve()):
        path = tmp_path / f"{curve.name}.json"
        curve.save(path)
        loaded = ErrorCurve.load(path)
        assert loaded == curve
        assert json.loads(path.read_text()) == curve.to_dict()
    on_disk = json.loads((tmp_path / "eps_t.json").read_text())
    assert on_disk == {
        "name": "eps_t",
        "mapping": "rrmse",
        "observation_pct": [50.0, 90.0],
        "error_mean": [0.2, 0.04],
    }


def test_curve_reads_a_file_written_by_another_stage(tmp_path):
    path = tmp_path / "eps_t.json"
    path.write_text(
        json.dumps(
            {
                "name": "eps_t",
                "mapping": "executed",
                "observation_pct": [50, 60, 70],
                "error_mean": [0.3, 0.2, 0.1],
                "error_std": None,
                "source": "trajectory eval",
                "model": "lstm",  # unknown keys are ignored
            }
        )
    )
    curve = ErrorCurve.load(path)
    assert curve.mapping == "executed" and curve.error_std is None
    assert curve(0.65) == pytest.approx(0.15)


def test_curve_from_accuracy():
    curve = ErrorCurve.from_accuracy([10, 100], [0.6, 0.95], [0.1, 0.02])
    assert curve.name == "eps_c"
    assert curve(1.0) == pytest.approx(0.05)
    assert curve.std_at(0.1) == pytest.approx(0.1)


GOOD = {"name": "eps_c", "observation_pct": [10, 50], "error_mean": [0.4, 0.1]}
MISSING = object()


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"name": MISSING}, "name"),
        ({"name": "accuracy"}, "name"),
        ({"observation_pct": [50, 10]}, "observation_pct"),
        ({"observation_pct": [10, 10]}, "observation_pct"),
        ({"observation_pct": [10, 150]}, "observation_pct"),
        ({"observation_pct": []}, "observation_pct"),
        ({"observation_pct": "10,50"}, "observation_pct"),
        ({"observation_pct": [10, True]}, "observation_pct"),
        ({"error_mean": [0.4]}, "error_mean"),
        ({"error_mean": [0.4, 1.5]}, "error_mean"),
        ({"error_mean": [0.4, "high"]}, "error_mean"),
        ({"error_std": [0.1, -0.1]}, "error_std"),
        ({"error_std": [0.1]}, "error_std"),
        ({"mapping": 3}, "mapping"),
        ({"source": ["x"]}, "source"),
    ],
)
def test_bad_curve_file_names_the_file_and_the_field(tmp_path, change, field):
    data = {**GOOD, **change}
    data = {k: v for k, v in data.items() if v is not MISSING}
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(DataError) as caught:
        ErrorCurve.load(path)
    assert caught.value.field == field
    assert str(path) in str(caught.value) and repr(field) in str(caught.value)


@pytest.mark.parametrize("text", ["{not json", "[1, 2]", ""])
def test_unreadable_curve_file_names_the_file(tmp_path, text):
    path = tmp_path / "broken.json"
    path.write_text(text)
    with pytest.raises(DataError, match=r"broken\.json"):
        ErrorCurve.load(path)


def test_missing_curve_file(tmp_path):
    with pytest.raises(DataError, match="not found"):
        ErrorCurve.load(tmp_path / "absent.json")


def test_completion_model_by_hand():
    model = CompletionModel(intent_curve(), trajectory_curve(), eps_f=0.2, form="paper")
    p_mu = (1 - 1e-5) ** 2 * 0.85
    assert model.teleoperation_success == pytest.approx(p_mu)
    assert model.conventional_success_probability() == pytest.approx(p_mu)
    # at x = 0.7: eps_c = 0.1 + (0.02 - 0.1) * 20 / 50 = 0.068, eps_t = 0.2 - 0.16 * 20 / 40 = 0.12
    p_sigma = ((1 - 0.068) + 0.068 * 0.8) * (1 - 0.12)
    assert model.autonomous_success(0.7) == pytest.approx(p_sigma)
    assert model.success_probability(0.7, 0.7) == pytest.approx(0.7 * p_mu + 0.3 * p_sigma)
    assert model.success_probability(1.0, 0.3) == pytest.approx(p_mu)


def test_corrected_model_by_hand():
    model = CompletionModel(intent_curve(), trajectory_curve(), eps_f=0.2)
    p_mu = (1 - 1e-5) ** 2 * 0.85
    # at x = 0.7: eps_c = 0.068, eps_t = 0.12; a caught wrong intention is a failure too
    p_sigma = (1 - 0.068) * (1 - 0.12)
    assert model.autonomous_success(0.7) == pytest.approx(p_sigma)
    assert model.success_probability(0.7, 0.7) == pytest.approx((1 - 0.7 * (1 - p_mu)) * p_sigma)
    assert model.success_probability(1.0, 0.3) == pytest.approx(p_mu)
    assert model.success_probability(0.0, 0.7) == pytest.approx(p_sigma)
    calibrated = CompletionModel(
        intent_curve(),
        trajectory_curve(),
        eps_f=0.2,
        calibration=IntentCalibration((0.5, 1.0), (0.4, 1.0)),
    )
    # leading belief 0.75 at the switch: P(right) = 0.7, read off the calibration, not eps_c
    assert calibrated.autonomous_success(0.7, 0.75) == pytest.approx(0.7 * (1 - 0.12))
    assert calibrated.autonomous_success(0.7) == pytest.approx(p_sigma)


def test_intent_calibration_is_monotone_and_matches_the_hit_rate():
    rng = np.random.default_rng(0)
    confidence = rng.uniform(0.5, 1.0, 20_000)
    truth_right = rng.random(20_000) < confidence**3  # overconfident beliefs
    beliefs = np.stack([confidence, 1 - confidence], axis=1)
    labels = np.where(truth_right, 0, 1)
    cal = IntentCalibration.fit(beliefs, labels, bins=20)
    assert np.all(np.diff(cal.accuracy) >= 0)
    assert cal(np.array([0.6, 0.8, 0.95])) == pytest.approx([0.6**3, 0.8**3, 0.95**3], abs=0.04)
    assert IntentCalibration.from_dict(cal.to_dict()) == cal
    with pytest.raises(CompletionParameterError, match="format"):
        IntentCalibration.from_dict({"confidence": [0.5]})


def test_completion_model_broadcasts_and_stays_a_probability():
    model = CompletionModel(intent_curve(), trajectory_curve(), eps_f=0.5, rho=0.6)
    p_tele = np.linspace(0, 1, 11)[:, None]
    switch = np.linspace(0, 1, 21)[None, :]
    p_o = model.success_probability(p_tele, switch)
    assert p_o.shape == (11, 21)
    assert np.all((p_o >= 0) & (p_o <= 1))
    # a later switch sees lower eps_c and eps_t, so it never lowers P_sigma
    assert np.all(np.diff(model.autonomous_success(switch[0])) >= 0)


def test_completion_model_from_files(tmp_path):
    intent_curve().save(tmp_path / "eps_c.json")
    trajectory_curve().save(tmp_path / "eps_t.json")
    model = CompletionModel.from_files(
        tmp_path / "eps_c.json", tmp_path / "eps_t.json", eps_f=0.1, rho=0.9
    )
    assert model.eps_c == intent_curve() and model.rho == 0.9
    assert model.eps_d == 1e-5 and model.eps_q == 1e-5


def test_error_detection_failure_rate():
    assert error_detection_failure_rate(10, 7) == pytest.approx(0.3)
    assert error_detection_failure_rate(4, 4) == 0.0
    assert error_detection_failure_rate(0, 0, if_no_wrong_switches=0.0) == 0.0
    with pytest.raises(CompletionParameterError, match="n_wrong_switches=0"):
        error_detection_failure_rate(0, 0)
    with pytest.raises(CompletionParameterError, match="n_detected"):
        error_detection_failure_rate(3, 4)
    with pytest.raises(CompletionParameterError, match="n_wrong_switches"):
        error_detection_failure_rate(-1, 0)
    with pytest.raises(CompletionParameterError, match="n_detected"):
        error_detection_failure_rate(5, 2.5)  # type: ignore[arg-type]
    assert error_detection_failure_rate(np.int64(8), np.int64(6)) == pytest.approx(0.25)
