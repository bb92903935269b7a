"""The task criterion: genuine letters pass; slipped ones and ones finished as another class fail.

The letters are the operator model's own pen references (paper frame, no robot), so the bank is
fast to make: 24 letters of each class to fit the judge, other seeds to test it.
"""

from __future__ import annotations

import numpy as np
import pytest

from modeswitch.errors import ModeswitchError
from modeswitch.testbed.handwriting import LETTERS, letter_reference
from modeswitch.testbed.operators import sample_style
from modeswitch.trajectory.criteria import (
    LetterJudge,
    TaskCriterion,
    calibration_table,
    change_point_score,
    letter_box,
    swapped_letters,
)
from modeswitch.trajectory.ink import Ink, letter_shape


def reference_ink(letter: str, seed: int) -> Ink:
    rng = np.random.default_rng(seed)
    reference = letter_reference(letter, rng, sample_style(rng))
    return Ink.from_path(reference.xyz.T, reference.pen_down)


@pytest.fixture(scope="module")
def judge() -> LetterJudge:
    inks, labels = [], []
    for letter in LETTERS:
        for seed in range(24):
            inks.append(reference_ink(letter, 1000 + seed))
            labels.append(letter)
    return LetterJudge().fit(inks, labels)


@pytest.fixture(scope="module")
def held_out() -> tuple[list[Ink], list[str]]:
    pairs = [
        (letter, reference_ink(letter, 5000 + seed)) for letter in LETTERS for seed in range(6)
    ]
    return [ink for _, ink in pairs], [letter for letter, _ in pairs]


def slipped(ink: Ink, fraction: float, direction_rad: float, size: float = 0.3) -> Ink:
    """The ink with the operator-skill slip: from ``fraction`` of the slots on, the pen moves
    by ``size`` of the letter's size (minimum jerk over 20 slots) and stays there."""
    start = round(fraction * ink.path.shape[1])
    u = np.clip((np.arange(ink.path.shape[1]) - start) / 20.0, 0.0, 1.0)
    ramp = u**3 * (10 - 15 * u + 6 * u**2)
    step = size * ink.size * np.array([np.cos(direction_rad), np.sin(direction_rad)])
    return Ink(ink.path + step[:, None] * ramp[None], ink.down)


def test_genuine_held_out_letters_pass(judge, held_out):
    verdicts = [judge.judge(ink, label) for ink, label in zip(*held_out, strict=True)]
    # the thresholds are percentiles of 24 letters a class here; for the judge fitted on 480
    # letters, benchmarks.judge_calibration measures 97-99 % on every held-out fold
    assert np.mean([v.success for v in verdicts]) >= 0.85
    assert all(v.recognised == label for v, label in zip(verdicts, held_out[1], strict=True))


def test_a_letter_with_a_slip_fails(judge, held_out):
    inks, labels = held_out
    cases = zip((0, 7, 14, 21), (0.3, 0.5, 0.6, 0.45), (0.0, 1.6, 3.1, 4.7), strict=True)
    assert sorted(labels[i] for i in (0, 7, 14, 21)) == list(LETTERS)
    for index, fraction, angle in cases:
        assert judge.judge(inks[index], labels[index]).success
        verdict = judge.judge(slipped(inks[index], fraction, angle), labels[index])
        assert not verdict.success, (labels[index], fraction, angle)


def test_a_letter_finished_as_another_class_fails(judge, held_out):
    inks, labels, handovers = swapped_letters(*held_out, [0.3, 0.5], np.random.default_rng(3))
    rejected = [
        not judge.judge(i, lab, h).success
        for i, lab, h in zip(inks, labels, handovers, strict=True)
    ]
    assert np.mean(rejected) == 1.0


def test_swapped_letters_start_where_the_operator_stopped(held_out):
    inks, _labels, handovers = swapped_letters(*held_out, [0.5], np.random.default_rng(0))
    assert len(inks) == len(held_out[0])
    for ink, cut, first in zip(inks, handovers, held_out[0], strict=True):
        np.testing.assert_array_equal(ink.path[:, :cut], first.path[:, :cut])
        assert np.linalg.norm(ink.path[:, cut] - ink.path[:, cut - 1]) < 0.003


def test_no_ink_and_a_jump_at_the_hand_over_fail(judge, held_out):
    ink, label = held_out[0][0], held_out[1][0]
    lifted = judge.judge(Ink(ink.path, np.zeros_like(ink.down)), label)
    assert not lifted.success and lifted.reasons == ["no ink on the paper"]
    cut = ink.path.shape[1] // 2
    jumped = Ink(np.concatenate([ink.path[:, :cut], ink.path[:, cut:] + 0.01], axis=1), ink.down)
    verdict = judge.judge(jumped, label, handover=cut)
    assert not verdict.success and any("jump" in r for r in verdict.reasons)
    assert judge.judge(ink, label, handover=cut).gap_m < 0.003


def test_calibration_table_counts_each_kind(judge, held_out):
    slips = [slipped(ink, 0.5, 1.0) for ink in held_out[0]]
    swapped = swapped_letters(*held_out, [0.4], np.random.default_rng(1))
    table = calibration_table(judge, held_out, (slips, held_out[1]), swapped)
    assert table["genuine_letters"] == table["slipped_letters"] == len(held_out[0])
    assert table["genuine_accepted"] >= 0.85 and table["slip_rejected"] >= 0.9
    assert table["swapped_rejected"] == 1.0


def test_a_slip_that_stretches_the_letter_is_caught_by_its_box_or_its_change_point(judge, held_out):
    """A slip along the letter's own height keeps the shape of a taller letter of the same
    class; the letter's box on the page (its bottom edge moves by the whole slip) and the change
    point of its residual against the nearest genuine letters still tell it apart."""
    inks, labels = held_out
    stretched = slipped(inks[0], 0.5, -np.pi / 2)
    verdict = judge.judge(stretched, labels[0])
    assert not verdict.success
    assert any("mm from where" in r or "shifted" in r for r in verdict.reasons), verdict.reasons
    moved = letter_box(stretched) - letter_box(inks[0])
    assert moved[1] < -0.2 * inks[0].size  # the bottom edge went down by most of the slip
    shape = judge.shape(stretched)
    assert judge.slip_score(shape, labels[0]) > judge.slip_score(judge.shape(inks[0]), labels[0])


def test_change_point_score_finds_a_step_and_ignores_a_smooth_residual():
    n = 64
    smooth = np.stack([np.sin(np.linspace(0, np.pi, n)), np.cos(np.linspace(0, np.pi, n))], 1)
    step = np.zeros((n, 2))
    step[40:, 0] = 0.5
    # one offset of 0.5 over 24 of 64 points: the drop is 40 * 24 / 64 * 0.25 / 64
    assert change_point_score(step) == pytest.approx(40 * 24 / 64 * 0.25 / 64)
    assert change_point_score(0.05 * smooth) < 0.1 * change_point_score(step)
    assert change_point_score(np.ones((n, 2))) == pytest.approx(0.0)
    assert change_point_score(step[:5]) == 0.0


def test_letter_box_is_left_bottom_right_top_of_the_ink():
    path = np.array([[0.0, 0.02, 0.05, 0.9], [0.01, -0.03, 0.04, 0.9]])
    ink = Ink(path, np.array([True, True, True, False]))
    np.testing.assert_allclose(letter_box(ink), [0.0, -0.03, 0.05, 0.04])


def test_shape_ignores_position_and_size():
    ink = reference_ink("a", 7)
    moved = Ink(ink.path * 1.3 + 0.05, ink.down)
    np.testing.assert_allclose(letter_shape(ink), letter_shape(moved), atol=1e-9)


def test_judge_checks_its_inputs(judge):
    with pytest.raises(ModeswitchError, match="not fitted"):
        LetterJudge().classify(np.zeros((64, 2)))
    with pytest.raises(ModeswitchError, match="class 'z'"):
        judge.judge(reference_ink("a", 1), "z")
    with pytest.raises(ModeswitchError, match="at least 2 genuine letters"):
        LetterJudge().fit([reference_ink("a", 1), reference_ink("b", 2)], ["a", "b"])
    with pytest.raises(ModeswitchError, match="percentile"):
        TaskCriterion(percentile=20)
    with pytest.raises(ModeswitchError, match="slip_percentile"):
        TaskCriterion(slip_percentile=10)
