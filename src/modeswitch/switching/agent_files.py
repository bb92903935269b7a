"""An agent folder: ``q_network.safetensors`` (weights only, never unpickled) and
``agent.json`` (the configuration, the switching rules and what the pipeline adds)."""

from __future__ import annotations

import hashlib
import json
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
