"""Every setting reachable from the command line, documented in its dataclass (#18)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from modeswitch.cli import build_parser, main
from modeswitch.cli.settings_options import field_docs, settings_from_args, settings_overrides
from modeswitch.intent import FCNConfig, IntentConfig, RocketConfig, TrainingConfig
from modeswitch.switching import EnvConfig
from modeswitch.switching.dqn_config import DQNConfig
from modeswitch.trajectory import PredictorConfig

SETTINGS = (DQNConfig, EnvConfig, FCNConfig, TrainingConfig, RocketConfig, PredictorConfig)
# command -> the settings it generates options for, and the fields it has flags of its own for
COMMANDS = {
    ("agent", "train"): {
        DQNConfig: {"total_steps", "num_envs", "seed"},
        EnvConfig: {"psi", "reward", "outcome", "slot_reward", "detection_margin"},
    },
    ("intent", "train"): {FCNConfig: set(), TrainingConfig: set(), RocketConfig: set()},
    ("trajectory", "train"): {PredictorConfig: {"arch", "channels", "seed"}},
}


@pytest.mark.parametrize("cls", SETTINGS, ids=lambda c: c.__name__)
def test_every_setting_says_what_it_means_where_it_is_declared(cls: type) -> None:
    docs = field_docs(cls)
    missing = [f.name for f in dataclasses.fields(cls) if not docs.get(f.name)]
    assert not missing, f"{cls.__name__} fields without a comment: {missing}"


def _help(command: tuple[str, ...]) -> str:
    parser = build_parser()
    sub = parser._subparsers._group_actions[0].choices[command[0]]  # type: ignore[union-attr]
    leaf = sub._subparsers._group_actions[0].choices[command[1]]  # type: ignore[union-attr]
    return leaf.format_help()


@pytest.mark.parametrize("command", list(COMMANDS), ids=" ".join)
def test_every_setting_has_an_option_with_its_default_in_the_help(command) -> None:
    text = " ".join(_help(command).split())
    for cls, own in COMMANDS[command].items():
        for f in dataclasses.fields(cls):
            if f.name in own or f.name == "reference_length":
                continue
            assert "--" + f.name.replace("_", "-") in text, f"{cls.__name__}.{f.name}"
    assert "(default: 0.95)" in text or command != ("agent", "train")


def test_the_options_given_override_the_base_and_nothing_else() -> None:
    args = build_parser().parse_args(
        [
            "agent",
            "train",
            "--out",
            "a",
            "--gamma",
            "0.5",
            "--hidden-sizes",
            "32,16",
            "--double-dqn",
            "--max-grad-norm",
            "none",
            "--on-detection",
            "replan",
        ]
    )
    assert settings_overrides(args, DQNConfig) == {
        "gamma": 0.5,
        "hidden_sizes": (32, 16),
        "double_dqn": True,
        "max_grad_norm": None,
    }
    assert settings_overrides(args, EnvConfig) == {"on_detection": "replan"}
    base = DQNConfig(max_grad_norm=10.0, batch_size=7)
    config = settings_from_args(args, DQNConfig, base)
    assert (config.gamma, config.hidden_sizes, config.double_dqn) == (0.5, (32, 16), True)
    assert config.max_grad_norm is None and config.batch_size == 7


def test_the_intent_options_build_the_blocks_and_keep_the_old_names(tmp_path: Path) -> None:
    from modeswitch.cli.intent import _params

    given = ["--epochs", "3", "--kernels", "4,3", "--rocket-gates", "2", "--weight-ema", "0.5"]
    args = build_parser().parse_args(
        ["intent", "train", "--data", "d", "--out", "m.safetensors", "--method", "ensemble", *given]
    )
    params = _params(args)
    assert params == IntentConfig(
        method="ensemble",
        network=FCNConfig(kernel_sizes=(4, 3), dilations=(1, 1)),
        training=TrainingConfig(max_epochs=3, weight_ema=0.5),
        rocket=RocketConfig(rocket_gates=2),
    )
    base = IntentConfig(network=FCNConfig(filters=8), training=TrainingConfig(patience=2))
    again = _params(
        build_parser().parse_args(["intent", "train", "--data", "d", "--out", "m.safetensors"]),
        base,
    )
    assert again == base


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["intent", "train", "--rocket-features", "5"], "invalid RocketConfig setting"),
        (["intent", "train", "--kernels", "4,3", "--dilations", "1"], "equal length"),
        (["trajectory", "train", "--model", "lstm", "--patience", "0"], "patience"),
        (["agent", "train", "--gamma", "2"], "gamma"),
    ],
)
def test_a_value_the_settings_refuse_is_a_clear_error(argv, message, tmp_path, capsys) -> None:
    from modeswitch.completion import ErrorCurve
    from test_intent_io import tiny_dataset

    data = tmp_path / "d.npz"
    tiny_dataset().save(data)
    beliefs = tmp_path / "b.npz"
    _belief_table().save(beliefs)
    curve = tmp_path / "eps_t.json"
    ErrorCurve("eps_t", np.array([10.0, 100.0]), np.array([0.5, 0.0])).save(curve)
    inputs = {
        "intent": ["--data", str(data), "--out", str(tmp_path / "m.safetensors")],
        "trajectory": ["--data", str(data), "--out", str(tmp_path / "t")],
        "agent": ["--beliefs", str(beliefs), "--eps-t", str(curve), "--out", str(tmp_path / "a")],
    }[argv[0]]
    assert main([*argv, *inputs, "--quiet"]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not (tmp_path / "m.safetensors").exists() and not (tmp_path / "a").exists()


def _belief_table():
    from modeswitch.switching import EpisodeTable

    rng = np.random.default_rng(0)
    beliefs = [rng.dirichlet(np.ones(2), size=20) for _ in range(10)]
    return EpisodeTable.from_trajectories(beliefs, np.arange(10) % 2, ("a", "b"))


def test_a_fixed_length_setting_takes_exactly_its_values(capsys) -> None:
    parser = build_parser()
    argv = ["trajectory", "train", "--data", "d", "--out", "o", "--model", "lstm"]
    args = parser.parse_args([*argv, "--observation-range", "0.2,0.8"])
    assert settings_overrides(args, PredictorConfig) == {"observation_range": (0.2, 0.8)}
    for bad in ("0.1", "0.1,0.5,0.9", ""):
        with pytest.raises(SystemExit):
            parser.parse_args([*argv, "--observation-range", bad])
        assert "expected 2 comma-separated values" in capsys.readouterr().err


def test_the_shortest_prefix_option_sets_both_recognisers_unless_told_apart() -> None:
    from modeswitch.cli.intent import _params

    base = [
        "intent",
        "train",
        "--data",
        "d",
        "--out",
        "m.safetensors",
        "--min-prefix-fraction",
        "0.3",
    ]
    both = _params(build_parser().parse_args(base))
    assert both.training.min_prefix_fraction == both.rocket.rocket_min_prefix_fraction == 0.3
    apart = _params(build_parser().parse_args([*base, "--rocket-min-prefix-fraction", "0.1"]))
    assert (apart.training.min_prefix_fraction, apart.rocket.rocket_min_prefix_fraction) == (
        0.3,
        0.1,
    )


def test_settings_given_where_nothing_uses_them_are_named_in_a_warning(tmp_path, capsys):
    from modeswitch.intent import IntentRecogniser
    from test_intent_io import tiny_dataset

    data, model = tmp_path / "d.npz", tmp_path / "m.safetensors"
    tiny_dataset().save(data)
    small = IntentConfig(
        network=FCNConfig(filters=4, dense_units=4), training=TrainingConfig(max_epochs=1)
    )
    with pytest.warns(UserWarning):  # the tiny set is too small to stop early on
        IntentRecogniser(small).fit(tiny_dataset()).save(model)
    argv = ["intent", "eval", "--data", str(data), "--model", str(model), "--json"]
    assert main([*argv, "--max-epochs", "3", "--filters", "2"]) == 0
    err = capsys.readouterr().err
    assert "--filters, --max-epochs ignored: --model without --folds evaluates that model" in err
