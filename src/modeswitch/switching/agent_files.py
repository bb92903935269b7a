"""An agent folder: ``q_network.safetensors`` (weights only, never unpickled) and
``agent.json`` (the configuration, the switching rules and what the pipeline adds)."""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import Any

from safetensors import SafetensorError
from safetensors.torch import load_file
from safetensors.torch import save as save_safetensors

from modeswitch.atomic import write_bytes, write_json
from modeswitch.errors import ModelFileError, ModeswitchError
from modeswitch.switching.dqn_config import DQNConfig
from modeswitch.switching.env import EnvConfig
from modeswitch.switching.qnetwork import DQNPolicy, QNetwork
from modeswitch.typed_fields import is_whole

AGENT_VERSION = 3  # the layout of an agent folder's agent.json


def save_agent(
    path: str | Path,
    policy: DQNPolicy,
    config: DQNConfig,
    env_config: EnvConfig,
    extra: dict[str, Any] | None = None,
) -> None:
    """An agent folder: ``q_network.safetensors`` (weights only) and ``agent.json``."""
    folder = Path(path)
    folder.mkdir(parents=True, exist_ok=True)
    weights = {k: v.contiguous() for k, v in policy.q_network.state_dict().items()}
    write_bytes(folder / "q_network.safetensors", save_safetensors(weights))
    digest = hashlib.sha256((folder / "q_network.safetensors").read_bytes()).hexdigest()
    write_json(
        folder / "agent.json",
        {
            "format": "modeswitch-dqn-agent",
            "version": AGENT_VERSION,
            "q_network_sha256": digest,
            "obs_dim": policy.q_network.obs_dim,
            "returns": policy.q_network.returns,
            "lagrange_multiplier": policy.lagrange,
            "dqn": config.to_dict(),
            "env": env_config.to_dict(),
            **(extra or {}),
        },
    )


def load_agent(path: str | Path) -> tuple[DQNPolicy, dict[str, Any]]:
    folder = Path(path)
    meta_path, weights_path = folder / "agent.json", folder / "q_network.safetensors"
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ModelFileError(
            f"{meta_path}: no agent here (expected agent.json from 'modeswitch agent train')"
        ) from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelFileError(f"{meta_path}: not a readable agent description ({exc})") from None
    if not isinstance(meta, dict):
        raise ModelFileError(f"{meta_path}: expected a JSON object, got {type(meta).__name__}")
    version = meta.get("version", 1)
    if not isinstance(version, int) or not 1 <= version <= AGENT_VERSION:
        raise ModelFileError(
            f"{meta_path}: field 'version' is {version!r}; this modeswitch reads agents of "
            f"versions 1..{AGENT_VERSION}"
        )
    if meta.get("format") != "modeswitch-dqn-agent":
        raise ModelFileError(
            f"{meta_path}: field 'format' is {meta.get('format')!r}, expected "
            f"'modeswitch-dqn-agent'"
        )
    _check_description(meta_path, meta)
    expected = meta.get("q_network_sha256")  # absent in agents saved before it was recorded
    if (
        expected is not None
        and weights_path.is_file()
        and hashlib.sha256(weights_path.read_bytes()).hexdigest() != expected
    ):
        raise ModelFileError(
            f"{weights_path}: the weights do not match agent.json's "
            f"q_network_sha256: the file is corrupt"
        )
    try:
        config = DQNConfig.from_dict(meta["dqn"])
        q = QNetwork(
            int(meta["obs_dim"]),
            config.hidden_sizes,
            dueling=config.dueling,
            returns=int(meta.get("returns", 1)),
        )
        q.load_state_dict(load_file(str(weights_path)))
        policy = DQNPolicy(q, meta.get("lagrange_multiplier"))
    except (
        OSError,
        KeyError,
        TypeError,
        RuntimeError,
        ValueError,
        SafetensorError,
        ModeswitchError,
    ) as exc:
        raise ModelFileError(
            f"{weights_path}: weights missing, corrupt or not matching "
            f"agent.json ({exc.__class__.__name__}: {exc})"
        ) from None
    return policy, meta


def _check_description(meta_path: Path, meta: dict[str, Any]) -> None:
    """The fields every reader of an agent folder takes on trust: the switching options, the
    completion model, the classes and the multiplier."""
    from modeswitch.completion import CompletionModel

    readers = {  # the completion's reader fills in the paper's defaults where they are missing
        "env": lambda: EnvConfig.from_dict(meta["env"]),
        "completion": lambda: CompletionModel.from_agent_meta(meta),
    }
    for key, read in readers.items():
        if meta.get(key) is None:
            continue
        if not isinstance(meta[key], dict):
            raise ModelFileError(f"{meta_path}: field {key!r} must be an object")
        try:
            read()
        except (ModeswitchError, KeyError, TypeError, ValueError, AttributeError) as exc:
            raise ModelFileError(f"{meta_path}: field {key!r}: {exc}") from None
    obs_dim = meta.get("obs_dim")
    if not is_whole(obs_dim) or obs_dim < 1:
        raise ModelFileError(f"{meta_path}: field 'obs_dim' must be a whole number >= 1")
    classes = meta.get("classes")
    if classes is not None and not (
        isinstance(classes, list)
        and len(classes) >= 2
        and all(isinstance(c, str) for c in classes)
        and len(set(classes)) == len(classes)
    ):
        raise ModelFileError(f"{meta_path}: field 'classes' must list two or more distinct names")
    multiplier = meta.get("lagrange_multiplier")
    if multiplier is not None and not (
        isinstance(multiplier, int | float)
        and not isinstance(multiplier, bool)
        and 0 <= multiplier < math.inf
    ):
        raise ModelFileError(
            f"{meta_path}: field 'lagrange_multiplier' must be a finite number >= 0 or null, "
            f"got {multiplier!r}"
        )


def check_agent_classes(agent: str | Path, meta: dict[str, Any], classes: Any, source: Any) -> None:
    """The agent was trained on the classes ``source`` holds, in their order (agents saved
    before agent.json named them pass)."""
    trained = meta.get("classes")
    if trained is not None and tuple(trained) != tuple(classes):
        raise ModelFileError(
            f"{Path(agent) / 'agent.json'}: the agent was trained on the classes {trained}; "
            f"{source} has {list(classes)}"
        )
