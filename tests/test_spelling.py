"""One spelling and one suffix (#18): the names before it still work, warning that they moved."""

import importlib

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


OLD_NAMES = [
    ("modeswitch.intent", "IntentRecognizer", "IntentRecogniser"),
    ("modeswitch.intent.train", "TrainingParams", "TrainingConfig"),
    ("modeswitch.intent.rocket_features", "RocketParams", "RocketConfig"),
    ("modeswitch.comms", "NRLinkParameters", "NRLinkConfig"),
    ("modeswitch.data.build", "BuildSpec", "BuildConfig"),
    ("modeswitch.data.importer", "ImportOptions", "ImportConfig"),
    ("modeswitch.data.rosbag", "BagOptions", "BagConfig"),
    ("modeswitch.testbed.operators", "OperatorProfile", "HandwritingStyle"),
    ("modeswitch.experiments.reproduce", "Profile", "ProfileConfig"),
]


@pytest.mark.parametrize(("module", "old", "new"), OLD_NAMES)
def test_the_names_before_one_suffix_warn_and_are_the_new_objects(module, old, new):
    mod = importlib.import_module(module)
    with pytest.warns(DeprecationWarning, match=f"{old} was renamed {new}"):
        assert getattr(mod, old) is getattr(mod, new)
    with pytest.raises(AttributeError, match="no attribute 'NoSuchName'"):
        mod.NoSuchName  # noqa: B018


def test_the_flat_intent_params_and_their_error_still_work():
    import modeswitch.intent as intent
    from modeswitch.errors import ConfigError
    from modeswitch.intent.onnx_export import OnnxIntentModel

    with pytest.warns(DeprecationWarning, match="IntentParams was renamed IntentConfig"):
        old = intent.IntentParams(filters=8, max_epochs=3, min_prefix_fraction=0.2)
    assert old == intent.IntentConfig(
        method="fcn",  # what IntentParams trained
        network=intent.FCNConfig(filters=8),
        training=intent.TrainingConfig(max_epochs=3, min_prefix_fraction=0.2),
        rocket=intent.RocketConfig(rocket_min_prefix_fraction=0.2),
    )
    with pytest.warns(DeprecationWarning, match="IntentParamError was renamed"):
        assert intent.IntentParamError is ConfigError  # what the blocks raise
    with pytest.raises(ConfigError):
        intent.FCNConfig(filters=0)
    assert OnnxIntentModel.from_recognizer.__name__ == "from_recognizer"
