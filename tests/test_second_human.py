"""The second human: the same past, slot for slot, then the same letter written on afresh."""

from __future__ import annotations

import numpy as np
import pytest

from modeswitch.data import Episode
from modeswitch.data.build import second_human
from modeswitch.errors import ModeswitchError
from modeswitch.testbed.handwriting import letter_continuation, letter_reference
from modeswitch.testbed.operators import sample_style


def original(letter: str, seed: int):
    rng = np.random.default_rng(seed)
    profile = sample_style(rng)
    return letter_reference(letter, rng, profile), profile


@pytest.mark.parametrize(
    ("letter", "seed", "fraction"), [("a", 3, 0.5), ("b", 4, 0.2), ("c", 5, 0.8), ("d", 6, 0.65)]
)
def test_continuation_matches_the_original_exactly_up_to_the_switch(letter, seed, fraction):
    reference, profile = original(letter, seed)
    switch = round(fraction * reference.slots)
    rng = np.random.default_rng(seed)
    sample_style(rng)
    second = letter_continuation(letter, rng, profile, switch, np.random.default_rng(99))
    np.testing.assert_array_equal(second.xyz[:switch], reference.xyz[:switch])
    np.testing.assert_array_equal(second.pen_down[:switch], reference.pen_down[:switch])
    np.testing.assert_array_equal(second.t[:switch], reference.t[:switch])
    # a different future, entered continuously
    tail = min(second.slots, reference.slots)
    assert not np.array_equal(second.xyz[switch:tail], reference.xyz[switch:tail])
    step = np.linalg.norm(np.diff(second.xyz[switch - 2 : switch + 3, :2], axis=0), axis=1)
    assert step.max() < 0.0025
    assert second.pen_down[-1] == reference.pen_down[-1]


def test_second_human_of_a_data_set_episode():
    reference, profile = original("a", 11)
    episode = Episode(
        label="a",
        k=np.zeros((2, reference.slots)),
        t=reference.t,
        slot_period_s=0.01,
        operator=profile.name,
        seed=11,
    )
    switch = reference.slots // 2
    second = second_human(episode, switch, metadata={"task_set": "letters"})
    np.testing.assert_array_equal(second.xyz[:switch], reference.xyz[:switch])
    other = second_human(episode, switch, variant=2)
    assert not np.array_equal(other.xyz[switch : switch + 50], second.xyz[switch : switch + 50])


def test_second_human_refuses_foreign_episodes():
    reference, _profile = original("a", 11)
    episode = Episode(
        label="a",
        k=np.zeros((2, reference.slots)),
        t=reference.t,
        slot_period_s=0.01,
        operator="someone else",
        seed=11,
    )
    with pytest.raises(ModeswitchError, match="not this testbed"):
        second_human(episode, 10)
    with pytest.raises(ModeswitchError, match="task set"):
        second_human(episode, 10, metadata={"task_set": "lasa"})
    recorded = Episode(label="a", k=np.zeros((2, 10)), t=np.arange(10.0), slot_period_s=0.01)
    with pytest.raises(ModeswitchError, match="not written by the simulated testbed"):
        second_human(recorded, 5)
    rng = np.random.default_rng(11)
    with pytest.raises(ModeswitchError, match="switch_slot"):
        letter_continuation("a", rng, sample_style(rng), 0, np.random.default_rng(1))
