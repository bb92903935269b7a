"""Closed-loop completion on the real simulated Panda: replaying the operator's own remainder
completes the letter; finishing with another letter's remainder does not."""

import pytest

from modeswitch.data.build import BuildConfig, build_dataset
from modeswitch.testbed.panda import PandaWriter
from modeswitch.trajectory.execution import (
    check_completion,
    nearest_template_classifier,
    panda_executor,
)


@pytest.fixture(scope="module")
def letters():
    return build_dataset(
        BuildConfig(task_set="letters", samples=8, seed=21), workers=2, progress=False
    )


def _q_rows(channels):
    return [channels.index(f"q{i}") for i in range(1, 8)]


def _complete(dataset, episode, remainder_q):
    switch = episode.length // 2
    channels = ("q1", "q2", "q3", "q4", "q5", "q6", "q7")
    with PandaWriter() as writer:
        execution = panda_executor(writer, dataset.channels)(episode, switch, remainder_q, channels)
    return check_completion(
        episode.ee[:, :switch],
        execution,
        episode.ee,
        episode.label,
        episode.pen_down,
        nearest_template_classifier(dataset),
    )


def test_perfect_prediction_completes_the_letter(letters):
    episode = letters[1]  # "b"
    remainder = episode.k[_q_rows(letters.channels), episode.length // 2 :]
    check = _complete(letters, episode, remainder)
    assert check.success, check.reasons


def test_wrong_letter_prediction_fails(letters):
    episode, other = letters[1], letters[2]  # finish a "b" with the second half of a "c"
    assert (episode.label, other.label) == ("b", "c")
    q = _q_rows(letters.channels)
    remainder = other.k[q, other.length // 2 :]
    check = _complete(letters, episode, remainder)
    assert not check.success
    assert check.max_deviation_m > check.tolerance_m


def test_the_path_classifier_pickles_to_a_worker_process(letters):
    import pickle

    classify = nearest_template_classifier(letters)
    again = pickle.loads(pickle.dumps(classify))  # the session runs' workers get it so
    assert [again(e.ee) for e in letters] == [classify(e.ee) for e in letters]
    assert [classify(e.ee) for e in letters] == [e.label for e in letters]
