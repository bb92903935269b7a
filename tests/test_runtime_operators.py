"""Episode replay and the operator-skill model (rho as occasional slips)."""

import dataclasses

import numpy as np
import pytest
from scipy.spatial import cKDTree

from modeswitch.data import Episode
from modeswitch.data.format import PANDA_CHANNELS
from modeswitch.errors import ModeswitchError
from modeswitch.runtime.network import binomial_interval
from modeswitch.runtime.operators import (
    NO_ERROR,
    EpisodeOperator,
    OperatorError,
    OperatorParameterError,
    OperatorSkill,
    errors_reach_robot,
    letter_size,
    min_jerk,
)

DT = 0.01
# A fixed linear "forward kinematics": pen tip = A q + c (metres), so the slip's joint mapping
# can be checked exactly.
A = np.array(
    [
        [0.30, -0.10, 0.05, 0.20, 0.00, 0.10, 0.02],
        [0.05, 0.25, -0.10, 0.00, 0.15, -0.05, 0.01],
        [0.02, 0.01, 0.20, -0.05, 0.03, 0.00, 0.10],
    ]
)


def _episode(length: int = 240, *, with_ee: bool = True) -> Episode:
    t = np.arange(length) * DT
    phase = 2 * np.pi * t / t[-1]
    basis = np.stack([np.sin(phase), np.cos(2 * phase), 0.3 * np.sin(3 * phase)])
    mixing = np.random.default_rng(0).normal(size=(7, 3)) * 0.05
    q = 0.2 + mixing @ basis
    v = np.gradient(q, DT, axis=1)
    a = np.gradient(v, DT, axis=1)
    wrench = np.zeros((6, length))
    ee = A @ q + np.array([[0.5], [0.0], [0.1]])
    pen = np.ones(length, dtype=bool)
    pen[:20] = pen[-20:] = False
    return Episode(
        label="a",
        k=np.concatenate([q, v, a, wrench]),
        t=t,
        slot_period_s=DT,
        ee=ee if with_ee else None,
        pen_down=pen,
    )


def _hausdorff(a: np.ndarray, b: np.ndarray) -> float:
    return float(max(cKDTree(b).query(a)[0].max(), cKDTree(a).query(b)[0].max()))


def test_replay_yields_exactly_the_episodes_commands():
    episode = _episode()
    operator = EpisodeOperator(episode, PANDA_CHANNELS)
    slots = list(operator)
    assert len(slots) == len(operator) == episode.length
    assert [s.slot for s in slots] == list(range(episode.length))
    assert np.array_equal(np.stack([s.k for s in slots], axis=1), episode.k)
    assert np.array_equal(np.stack([s.ee for s in slots], axis=1), episode.ee)
    assert [s.pen_down for s in slots] == list(episode.pen_down)
    assert np.array_equal(operator.command(17), episode.k[:, 17])
    assert not operator.failed and operator.error_slot == -1


def test_failure_rate_matches_one_minus_rho():
    skill = OperatorSkill(rho=0.85)
    episodes = [_episode(100)] * 20_000
    errors = skill.draw(episodes, np.random.default_rng(5))
    low, high = binomial_interval(int(errors.failed.sum()), len(errors))
    assert low <= 0.15 <= high
    assert np.all(errors.error_slot[~errors.failed] == -1)
    assert not OperatorSkill(rho=1.0).draw(episodes[:500], np.random.default_rng(0)).failed.any()
    assert OperatorSkill(rho=0.0).draw(episodes[:500], np.random.default_rng(0)).failed.all()


def test_draws_are_deterministic_and_error_slots_lie_in_the_writing_span():
    skill = OperatorSkill(rho=0.0, slip_slots=10)
    episode = _episode()
    assert skill.writing_span(episode) == (20, 210)
    a = skill.draw([episode] * 2000, np.random.default_rng(3))
    b = skill.draw([episode] * 2000, np.random.default_rng(3))
    assert np.array_equal(a.error_slot, b.error_slot)
    assert np.array_equal(a.direction_rad, b.direction_rad)
    assert a.error_slot.min() >= 20 and a.error_slot.max() < 210
    assert a.error_slot.max() - a.error_slot.min() > 150  # spread over the span
    late = dataclasses.replace(skill, window=(0.5, 1.0)).draw(
        [episode] * 500, np.random.default_rng(3)
    )
    assert late.error_slot.min() >= 20 + 95


def test_a_slip_moves_the_pen_by_the_chosen_share_of_the_letter_and_fails_the_shape():
    episode = _episode()
    skill = OperatorSkill(rho=0.0, slip_fraction=0.3, slip_slots=20)
    operator = EpisodeOperator(episode, PANDA_CHANNELS, OperatorError(True, 100, 0.7), skill)
    q = operator.commands[:7]
    assert np.array_equal(operator.commands[:, :100], episode.k[:, :100])
    offset = operator.ee - episode.ee
    size = letter_size(episode.ee, episode.pen_down)
    assert np.linalg.norm(offset[:, -1]) == pytest.approx(0.3 * size, rel=1e-9)
    assert offset[:, -1] == pytest.approx(0.3 * size * np.array([np.cos(0.7), np.sin(0.7), 0]))
    # The joint commands reach the intended pen path through the (here exact) kinematics.
    assert A @ q + np.array([[0.5], [0.0], [0.1]]) == pytest.approx(operator.ee, abs=1e-9)
    rest = slice(100, None)
    pen = episode.pen_down[rest]
    deviation = _hausdorff(operator.ee[:2, rest][:, pen].T, episode.ee[:2, rest][:, pen].T)
    assert deviation > 0.10 * size  # the completion check's shape tolerance


def test_the_slip_keeps_velocity_and_acceleration_consistent():
    episode = _episode()
    skill = OperatorSkill(rho=0.0, slip_slots=25)
    operator = EpisodeOperator(episode, PANDA_CHANNELS, OperatorError(True, 60, 2.0), skill)
    dq, dv, da = (
        operator.commands[r] - episode.k[r] for r in (slice(0, 7), slice(7, 14), slice(14, 21))
    )
    assert np.abs(dq).max() > 0

    # The velocity and acceleration offsets integrate (trapezoid rule) to the angle offsets.
    def integral(rate: np.ndarray) -> np.ndarray:
        steps = 0.5 * (rate[:, 1:] + rate[:, :-1]) * DT
        return np.concatenate([np.zeros((7, 1)), np.cumsum(steps, axis=1)], axis=1)

    scale_q, scale_v = np.abs(dq).max(), np.abs(dv).max()
    assert np.abs(integral(dv) - dq).max() < 0.01 * scale_q
    assert np.abs(integral(da) - dv).max() < 0.01 * scale_v
    assert np.all(dv[:, 86:] == 0) and np.all(da[:, 86:] == 0)


def test_without_a_pen_path_the_slip_is_along_the_main_joint_motion():
    episode = _episode(with_ee=False)
    skill = OperatorSkill(rho=0.0, joint_slip_rad=0.04)
    operator = EpisodeOperator(episode, PANDA_CHANNELS, OperatorError(True, 50, 0.0), skill)
    dq = operator.commands[:7, -1] - episode.k[:7, -1]
    assert np.linalg.norm(dq) == pytest.approx(0.04)
    assert operator.ee is None


def test_min_jerk_profile():
    s, ds, dds = min_jerk(np.array([-1.0, 0.0, 0.5, 1.0, 2.0]))
    assert s == pytest.approx([0, 0, 0.5, 1, 1])
    assert ds == pytest.approx([0, 0, 1.875, 0, 0])
    assert dds == pytest.approx([0, 0, 0, 0, 0])


def test_the_error_reaches_the_robot_only_when_the_operator_controls_it_after_the_error():
    episode = _episode()
    operator = EpisodeOperator(episode, PANDA_CHANNELS, OperatorError(True, 100, 0.0))
    tele = np.zeros(episode.length, dtype=bool)
    tele[:90] = True  # autonomous from slot 90, before the error
    assert not operator.error_reaches_robot(tele)
    tele[150] = True  # a fallback hands control back after the error
    assert operator.error_reaches_robot(tele)
    assert operator.error_reaches_robot(np.ones(episode.length, dtype=bool))
    perfect = EpisodeOperator(episode, PANDA_CHANNELS, NO_ERROR)
    assert not perfect.error_reaches_robot(np.ones(episode.length, dtype=bool))


def test_vectorised_reach_matches_the_per_episode_one():
    rng = np.random.default_rng(2)
    episode = _episode(120)
    errors = OperatorSkill(rho=0.5).draw([episode] * 300, rng)
    tele = np.zeros((300, 120), dtype=bool)
    switch = rng.integers(0, 121, size=300)
    tele[np.arange(120) < switch[:, None]] = True
    fallback = rng.random(300) < 0.3
    tele[fallback, 110] = True
    reach = errors_reach_robot(errors, tele)
    for i in range(300):
        operator = EpisodeOperator(episode, PANDA_CHANNELS, errors[i])
        assert reach[i] == operator.error_reaches_robot(tele[i])
    assert 0 < reach.sum() < errors.failed.sum()


def test_skill_operator_draws_and_builds():
    episode = _episode()
    skill = OperatorSkill(rho=0.0)
    a = skill.operator(episode, PANDA_CHANNELS, np.random.default_rng(9))
    b = skill.operator(episode, PANDA_CHANNELS, np.random.default_rng(9))
    assert a.failed and a.error_slot == b.error_slot
    assert np.array_equal(a.commands, b.commands)
    assert not np.array_equal(a.commands, episode.k)


@pytest.mark.parametrize(
    ("build", "words"),
    [
        (lambda: OperatorSkill(rho=1.2), "rho"),
        (lambda: OperatorSkill(slip_fraction=0.0), "slip_fraction"),
        (lambda: OperatorSkill(slip_slots=0), "slip_slots"),
        (lambda: OperatorSkill(window=(0.6, 0.4)), "window"),
        (lambda: EpisodeOperator(_episode(), PANDA_CHANNELS[:5]), "channels"),
        (
            lambda: EpisodeOperator(_episode(), PANDA_CHANNELS, OperatorError(True, 999)),
            "error_slot",
        ),
        (
            lambda: EpisodeOperator(
                _episode(), tuple(f"c{i}" for i in range(27)), OperatorError(True, 10)
            ),
            "q1..q7",
        ),
        (lambda: EpisodeOperator(_episode(), PANDA_CHANNELS).command(240), "slot 240"),
        (
            lambda: EpisodeOperator(_episode(), PANDA_CHANNELS).error_reaches_robot(
                np.ones(3, dtype=bool)
            ),
            "shape",
        ),
    ],
)
def test_bad_inputs_raise_clear_errors(build, words):
    with pytest.raises(OperatorParameterError, match=words) as info:
        build()
    assert isinstance(info.value, ModeswitchError)
