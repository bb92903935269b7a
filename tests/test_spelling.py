"""One spelling, summarise (#18): the American names still work, warning that they moved."""

import numpy as np
import pytest

from modeswitch.data import inspect
from modeswitch.switching import evaluate


def test_the_old_spellings_warn_and_give_the_same_summaries():
    per_episode = {
        key: np.array([0.0, 1.0]) for key in ("wrong_switches", *evaluate.SUMMARY_KEYS, "return")
    }
    with pytest.warns(DeprecationWarning, match="summarize was renamed summarise"):
        old = evaluate.summarize(per_episode, 0.9)
    assert old == evaluate.summarise(per_episode, 0.9)
    assert inspect.summarize.__wrapped__ is inspect.summarise
