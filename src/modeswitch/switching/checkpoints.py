"""Training checkpoints (``<out>/checkpoints/step-<N>/``): the networks and Adam state as
safetensors, the replay buffer and environment state as NPZ, the counters, RNG states and log as
JSON. A checkpoint is written to a temporary folder, renamed, and only then named in
``latest.json``, so a run killed at any moment resumes from the last complete checkpoint."""

from __future__ import annotations

import hashlib
import json
import re
import shutil
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file
from safetensors.torch import save as save_safetensors

from modeswitch.atomic import load_npz, save_npz, write_bytes, write_json
from modeswitch.errors import ModelFileError, ModeswitchError
from modeswitch.switching.dqn_config import DQNConfig
from modeswitch.switching.env import CompletionLike, EnvConfig
from modeswitch.switching.episodes import EpisodeTable
from modeswitch.switching.qnetwork import QNetwork
from modeswitch.switching.replay import NStepWindow, ReplayBuffer
from modeswitch.switching.vector_env import ModeSwitchVectorEnv

CHECKPOINT_VERSION = 3  # the layout of checkpoints/step-N/ (state.json and its files)


@dataclass
class TrainingState:
    """Counters and running statistics that a checkpoint carries besides the big arrays."""

    vector_step: int = 0
    gradient_steps: int = 0
    wall_s: float = 0.0
    log: list[dict[str, float]] = field(default_factory=list)
    window: dict[str, list[float]] = field(default_factory=dict)
    running_return: np.ndarray | None = None
    lagrange: float | None = None

    @property
    def env_steps(self) -> int:
        return self.vector_step


@dataclass
class TrainingRun:
    """Everything a training run changes and a checkpoint saves and restores."""

    q: QNetwork
    target: QNetwork
    optimizer: torch.optim.Optimizer
    buffer: ReplayBuffer
    window: NStepWindow
    envs: ModeSwitchVectorEnv
    state: TrainingState
    rng: np.random.Generator


def problem_key(table: EpisodeTable, completion: CompletionLike, env_config: EnvConfig) -> str:
    """SHA-256 of what a run is trained on: the belief table, the completion model and the
    environment's options (a resumed run must be on the same problem)."""
    digest = hashlib.sha256()
    for array in (table.beliefs, table.offsets, table.labels):
        digest.update(np.ascontiguousarray(array).tobytes())
    describe = getattr(completion, "describe", None)
    model = (
        describe()
        if callable(describe)
        else {"rho": completion.rho, "eps_d": completion.eps_d, "eps_q": completion.eps_q}
    )
    digest.update(
        json.dumps(
            {"env": env_config.to_dict(), "completion": model}, sort_keys=True, default=str
        ).encode()
    )
    return digest.hexdigest()


def save_checkpoint(
    ckpt_dir: Path,
    config: DQNConfig,
    run: TrainingRun,
    obs: np.ndarray,
    keep: int = 2,
    problem: str | None = None,
) -> Path:
    """Write a complete checkpoint folder, then point ``latest.json`` at it (both atomic)."""
    name = f"step-{run.state.env_steps:012d}"
    final = ckpt_dir / name
    tmp = ckpt_dir / f".{name}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    tensors = {f"q.{k}": v.contiguous() for k, v in run.q.state_dict().items()}
    tensors.update({f"target.{k}": v.contiguous() for k, v in run.target.state_dict().items()})
    write_bytes(tmp / "networks.safetensors", save_safetensors(tensors))
    opt_tensors, opt_meta = _flatten_optimizer(run.optimizer)
    write_bytes(tmp / "optimizer.safetensors", save_safetensors(opt_tensors))
    env_state = run.envs.get_state()
    save_npz(tmp / "replay.npz", **run.buffer.arrays())
    save_npz(
        tmp / "env.npz",
        obs=obs,
        **{f"env.{k}": v for k, v in env_state["arrays"].items()},
        **{f"nstep.{k}": v for k, v in run.window.state().items()},
    )
    write_json(
        tmp / "state.json",
        {
            "version": CHECKPOINT_VERSION,
            "config": config.to_dict(),
            "problem": problem,
            **_counters(run.state),
            "optimizer": opt_meta,
            "rng": run.rng.bit_generator.state,
            "env_rngs": env_state["rngs"],
        },
    )
    shutil.rmtree(final, ignore_errors=True)
    tmp.rename(final)
    write_json(ckpt_dir / "latest.json", {"checkpoint": name, "step": run.state.env_steps})
    for old in sorted(ckpt_dir.glob("step-*"))[:-keep]:
        shutil.rmtree(old, ignore_errors=True)
    return final


def _counters(state: TrainingState) -> dict[str, Any]:
    """``state`` as state.json's fields."""
    running = None if state.running_return is None else state.running_return.tolist()
    return {
        "vector_step": state.vector_step,
        "gradient_steps": state.gradient_steps,
        "wall_s": state.wall_s,
        "log": state.log,
        "window": state.window,
        "running_return": running,
        "lagrange": state.lagrange,
    }


def _restore_counters(state: TrainingState, meta: dict[str, Any]) -> None:
    state.vector_step, state.gradient_steps = meta["vector_step"], meta["gradient_steps"]
    state.wall_s, state.log, state.window = meta["wall_s"], meta["log"], meta["window"]
    if meta.get("running_return") is not None:
        state.running_return = np.array(meta["running_return"], dtype=np.float64)
    state.lagrange = meta.get("lagrange")


class _CheckpointFiles(NamedTuple):
    folder: Path
    meta: dict[str, Any]
    networks: dict[str, torch.Tensor]
    optimizer: dict[str, torch.Tensor]
    replay: dict[str, np.ndarray]
    env: dict[str, np.ndarray]


def load_checkpoint(
    ckpt_dir: Path, config: DQNConfig, run: TrainingRun, problem: str | None = None
) -> np.ndarray:
    """Restore everything ``save_checkpoint`` wrote into ``run``; returns the current
    observations."""
    files = _read_checkpoint(ckpt_dir)
    _check_checkpoint(files, config, problem)
    nets, meta = files.networks, files.meta
    try:
        run.q.load_state_dict({k[2:]: v for k, v in nets.items() if k.startswith("q.")})
        run.target.load_state_dict({k[7:]: v for k, v in nets.items() if k.startswith("target.")})
        run.optimizer.load_state_dict(_unflatten_optimizer(files.optimizer, meta["optimizer"]))
    except (RuntimeError, ValueError) as exc:  # another reward, observation or network
        raise ModeswitchError(
            f"{files.folder}: the checkpoint was trained on a different problem "
            f"({exc.__class__.__name__}); use a fresh --out"
        ) from None
    run.buffer.restore(files.replay)
    run.window.restore({k[6:]: v for k, v in files.env.items() if k.startswith("nstep.")})
    run.envs.set_state(
        {
            "arrays": {k[4:]: v for k, v in files.env.items() if k.startswith("env.")},
            "rngs": meta["env_rngs"],
        }
    )
    run.rng.bit_generator.state = meta["rng"]
    _restore_counters(run.state, meta)
    return files.env["obs"]


def _read_checkpoint(ckpt_dir: Path) -> _CheckpointFiles:
    """The files of the checkpoint ``latest.json`` names."""
    try:
        latest = json.loads((ckpt_dir / "latest.json").read_text(encoding="utf-8"))
        if not re.fullmatch(r"step-[0-9]+", str(latest["checkpoint"])):  # nothing outside
            raise ValueError(f"'checkpoint' is {latest['checkpoint']!r}, expected step-<N>")
        folder = ckpt_dir / latest["checkpoint"]
        meta = json.loads((folder / "state.json").read_text(encoding="utf-8"))
        nets = load_file(str(folder / "networks.safetensors"))
        opt_tensors = load_file(str(folder / "optimizer.safetensors"))
        replay = load_npz(folder / "replay.npz")
        env_arrays = load_npz(folder / "env.npz")
    except (
        OSError,
        KeyError,
        TypeError,
        ValueError,
        EOFError,
        zipfile.BadZipFile,
        SafetensorError,
    ) as exc:
        raise ModelFileError(f"{ckpt_dir}: cannot read the latest checkpoint ({exc})") from None
    return _CheckpointFiles(folder, meta, nets, opt_tensors, replay, env_arrays)


def _check_checkpoint(files: _CheckpointFiles, config: DQNConfig, problem: str | None) -> None:
    """A run resumes only a checkpoint of its own version, problem and configuration."""
    folder, meta = files.folder, files.meta
    if meta.get("version") != CHECKPOINT_VERSION:
        raise ModelFileError(
            f"{folder}: checkpoint version {meta.get('version')}, expected {CHECKPOINT_VERSION}"
        )
    if problem is not None and meta.get("problem") != problem:
        raise ModeswitchError(
            f"{folder}: the checkpoint was trained on another problem (belief "
            f"table, completion model or environment options differ); use a "
            f"fresh --out, or --no-resume to start afresh"
        )
    saved = DQNConfig.from_dict(meta["config"])
    if _resume_key(saved) != _resume_key(config):
        raise ModeswitchError(
            f"{folder}: the checkpoint was trained with a different "
            f"configuration; use a fresh --out or the same options"
        )


def _resume_key(config: DQNConfig) -> dict[str, Any]:
    """A resumed run may change how long it runs and how it logs, nothing else."""
    out = config.to_dict()
    for name in ("total_steps", "log_interval", "eval_interval", "checkpoint_interval"):
        out.pop(name)
    return out


def _flatten_optimizer(
    optimizer: torch.optim.Optimizer,
) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    sd = optimizer.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    for index, slots in sd["state"].items():
        for key, value in slots.items():
            tensors[f"{index}.{key}"] = torch.as_tensor(value).contiguous()
    return tensors, {"param_groups": sd["param_groups"]}


def _unflatten_optimizer(tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> dict[str, Any]:
    state: dict[int, dict[str, torch.Tensor]] = {}
    for name, value in tensors.items():
        index, key = name.split(".", 1)
        state.setdefault(int(index), {})[key] = value
    return {"state": state, "param_groups": meta["param_groups"]}
