"""Closed-loop completion check with a fake executor: perfect succeeds, wrong letter fails."""

from __future__ import annotations

import numpy as np
import pytest

from modeswitch.errors import ModeswitchError
from modeswitch.trajectory import (
    CompletionTolerance,
    ConstantVelocity,
    Execution,
    check_completion,
    executed_failure_curve,
    nearest_template_classifier,
    panda_executor,
)
from modeswitch.trajectory.execution import failure_curve, failure_table
from modeswitch.trajectory.synthetic import planar_fk, synthetic_dataset
from modeswitch.trajectory.templates import resample_to_phase


@pytest.fixture(scope="module")
def data():
    return synthetic_dataset(n_per_class=8, seed=5)


def nearest_mean_classifier(data):
    """Labels a whole pen path by the nearest class-mean path (resampled to 50 points)."""
    means = {
        c: np.mean([resample_to_phase(e.ee[:2], 50) for e in data if e.label == c], axis=0)
        for c in data.classes
    }

    def classify(path):
        shape = resample_to_phase(path[:2], 50)
        return min(means, key=lambda c: np.sum((means[c] - shape) ** 2))

    return classify


def fk_executor(episode, switch, predicted, channels):
    return Execution(ee=planar_fk(predicted), pen_contact=np.ones(predicted.shape[1], bool))


class TruthPredictor:
    """Predicts exactly the true remainder (the perfect prediction)."""

    name, channels_ = "truth", ("q1", "q2", "q3")

    def __init__(self, data):
        self.data = data

    def predict_many(self, prefixes, labels, horizons=None):
        out = []
        for prefix in prefixes:
            n = prefix.shape[1]
            episode = next(e for e in self.data if np.array_equal(e.k[:, :n], prefix))
            out.append(episode.k[:3, n:])
        return out


def test_perfect_execution_succeeds(data):
    episode = data.episodes[0]
    switch = 50
    execution = fk_executor(episode, switch, episode.k[:3, switch:], ("q1", "q2", "q3"))
    check = check_completion(
        episode.ee[:, :switch],
        execution,
        episode.ee,
        episode.label,
        episode.pen_down,
        nearest_mean_classifier(data),
    )
    assert check.success, check.reasons
    assert check.max_deviation_m < 1e-9 and check.recognised == episode.label


def test_wrong_letter_execution_fails(data):
    episode = data.episodes[0]
    other = next(e for e in data if e.label != episode.label)
    switch = 50
    wrong_q = resample_to_phase(other.k[:3, int(0.5 * other.length) :], episode.length - switch)
    execution = fk_executor(episode, switch, wrong_q, ("q1", "q2", "q3"))
    check = check_completion(
        episode.ee[:, :switch],
        execution,
        episode.ee,
        episode.label,
        episode.pen_down,
        nearest_mean_classifier(data),
    )
    assert not check.success
    assert any("deviates" in r for r in check.reasons)


def test_lifted_pen_and_misrecognition_fail_on_their_own(data):
    episode = data.episodes[0]
    switch = 50
    perfect = planar_fk(episode.k[:3, switch:])
    lifted = Execution(ee=perfect, pen_contact=np.zeros(perfect.shape[1], bool))
    check = check_completion(
        episode.ee[:, :switch], lifted, episode.ee, episode.label, episode.pen_down
    )
    assert not check.success and any("contact" in r for r in check.reasons)
    check = check_completion(
        episode.ee[:, :switch],
        Execution(perfect),
        episode.ee,
        episode.label,
        episode.pen_down,
        classifier=lambda path: "zz",
    )
    assert not check.success and any("recognised" in r for r in check.reasons)


def test_tolerance_is_relative_to_the_letter_size(data):
    episode = data.episodes[0]
    switch = 50
    perfect = planar_fk(episode.k[:3, switch:])
    size = np.max(np.ptp(episode.ee[:2], axis=1))
    shifted = perfect + np.array([[0.05 * size], [0.0], [0.0]])
    loose = check_completion(
        episode.ee[:, :switch],
        Execution(shifted),
        episode.ee,
        episode.label,
        tolerance=CompletionTolerance(relative_deviation=0.1),
    )
    tight = check_completion(
        episode.ee[:, :switch],
        Execution(shifted),
        episode.ee,
        episode.label,
        tolerance=CompletionTolerance(relative_deviation=0.02),
    )
    assert loose.success and not tight.success
    assert loose.letter_size_m == pytest.approx(size)
    with pytest.raises(ModeswitchError):
        CompletionTolerance(relative_deviation=0)


def test_executed_failure_curve(data):
    classifier = nearest_mean_classifier(data)
    perfect = executed_failure_curve(
        TruthPredictor(data),
        data,
        fk_executor,
        classifier=classifier,
        observation_pct=(30, 60, 90),
        oracle_horizon=True,
        progress=False,
    )
    assert perfect["mapping"] == "executed"
    # nothing measured before 30 %: nothing observed is not credited, and 100 % needs no robot
    assert perfect["observation_pct"] == [0, 30, 60, 90, 100]
    assert perfect["error_mean"] == [1.0, 0.0, 0.0, 0.0, 0.0]
    details = []
    cv = executed_failure_curve(
        ConstantVelocity().fit(data),
        data,
        fk_executor,
        classifier=classifier,
        observation_pct=(30, 90),
        oracle_horizon=True,
        progress=False,
        details=details,
    )
    assert cv["error_mean"][1] > 0.5
    assert cv["error_mean"][1] >= cv["error_mean"][2]
    # no completion measured at all (no task ended on the right intention, say): none credited
    empty = failure_curve(failure_table([], "task"), "none")
    assert empty["observation_pct"] == [0, 99, 100] and empty["error_mean"] == [1.0, 1.0, 0.0]
    assert len(details) == 2 * len(data)


def test_nearest_template_classifier_recognises_whole_letters(data):
    classify = nearest_template_classifier(data)
    correct = [classify(e.ee) == e.label for e in data]
    assert np.mean(correct) > 0.9


def test_panda_executor_starts_from_the_switch_state_and_reads_contact():
    from types import SimpleNamespace

    names = [f"{k}{i}" for k in "qva" for i in range(1, 8)]
    k = np.arange(21 * 10, dtype=float).reshape(21, 10)
    episode = SimpleNamespace(k=k)
    calls = {}

    class FakeWriter:
        def execute(self, q_start, v_start, q_targets):
            calls.update(q_start=q_start, v_start=v_start, q_targets=q_targets)
            n = len(q_targets)
            return SimpleNamespace(tip=np.ones((n, 3)), contact_force=np.linspace(0, 2, n))

    channels = tuple(f"q{i}" for i in range(1, 8))
    predicted = np.full((7, 4), 0.5)
    execution = panda_executor(FakeWriter(), names)(episode, 6, predicted, channels)
    np.testing.assert_array_equal(calls["q_start"], k[:7, 5])
    np.testing.assert_array_equal(calls["v_start"], k[7:14, 5])
    assert calls["q_targets"].shape == (4, 7)
    assert execution.ee.shape == (3, 4)
    assert execution.pen_contact.tolist() == [False, True, True, True]
