"""N mode-switching environments stepped at once in numpy, with same-step auto-reset.

Sub-environment i behaves exactly like ``ModeSwitchEnv`` reset with seed ``seed + i`` (and, in
sequential order, episode offset i and stride N): the same draws from the same generator in the
same order, so the transitions are identical (tested). When a sub-environment finishes, the
returned observation is already the first one of its next episode; the last observation of the
finished episode is in ``infos["final_obs"]`` and the finished episode's summary (the keys of
``episode_summary``) in ``infos`` as arrays, valid where ``infos["episode_done"]`` is True.

With ``autoreset=False`` (Gymnasium's ``AutoresetMode.DISABLED``) a finished sub-environment
stays as it ended until the next ``reset`` (all of them, or those in
``options["reset_mask"]``): later steps neither move it nor report it again.
``reset(options={"episodes": e, "uniforms": u})`` plays exactly episode e[i] with the draws
u[i] in sub-environment i (no generator is drawn from), as the hindsight oracle needs.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode

from modeswitch.switching.env import AUTO, N_UNIFORMS, TELE, CompletionLike, EnvArrays, EnvConfig
from modeswitch.switching.episodes import EpisodeTable

_COUNTERS = ("switches", "fallbacks", "wrong_switches", "caught")
_STATE = (
    "episode",
    "t",
    "mode",
    "intention",
    "d",
    "last_switch",
    "anchor",
    "uniforms",
    "next_sequential",
    "finished",
    *_COUNTERS,
)


class ModeSwitchVectorEnv(gym.vector.VectorEnv):
    metadata: ClassVar[dict[str, Any]] = {
        "autoreset_mode": AutoresetMode.SAME_STEP,
        "render_modes": [],
    }

    def __init__(
        self,
        table: EpisodeTable,
        completion: CompletionLike,
        num_envs: int,
        config: EnvConfig | None = None,
        *,
        arrays: EnvArrays | None = None,
        autoreset: bool = True,
        **options: Any,
    ) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        config = replace(config or EnvConfig(), **options) if options else (config or EnvConfig())
        self.arrays = arrays if arrays is not None else EnvArrays(table, completion, config)
        self.config = self.arrays.config
        self.num_envs = num_envs
        self.autoreset = autoreset
        if not autoreset:
            self.metadata = {**self.metadata, "autoreset_mode": AutoresetMode.DISABLED}
        self.single_observation_space = self.arrays.observation_space()
        self.single_action_space = gym.spaces.Discrete(2)
        self.observation_space = gym.vector.utils.batch_space(
            self.single_observation_space, num_envs
        )
        self.action_space = gym.spaces.MultiDiscrete(np.full(num_envs, 2))
        self._rngs: list[np.random.Generator] = []
        n = num_envs
        self.episode = np.zeros(n, dtype=np.int64)
        self.t = np.zeros(n, dtype=np.int64)
        self.mode = np.zeros(n, dtype=np.int64)
        self.intention = np.full(n, -1, dtype=np.int64)
        self.d = np.ones(n, dtype=np.int64)
        self.last_switch = np.full(n, -1, dtype=np.int64)
        self.anchor = np.full(n, -1, dtype=np.int64)
        self.uniforms = np.zeros((n, N_UNIFORMS))
        self.next_sequential = np.arange(n, dtype=np.int64)
        self.finished = np.zeros(n, dtype=bool)  # ended, waiting for reset (autoreset off)
        for name in _COUNTERS:
            setattr(self, name, np.zeros(n, dtype=np.int64))

    @property
    def n_episodes(self) -> int:
        return int(self.arrays.labels.shape[0])

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        options = options or {}
        given = "episodes" in options
        # the oracle's explicit reset needs no generator: it makes none unless seeded
        if seed is not None or (not self._rngs and (self.autoreset or not given)):
            self._rngs = [
                seeding.np_random(None if seed is None else seed + i)[0]
                for i in range(self.num_envs)
            ]
        if given:
            self.next_sequential = np.arange(self.num_envs, dtype=np.int64)
            self._reset_to(options)
            self.finished[:] = False
        elif "reset_mask" in options:  # Gymnasium's partial reset, for autoreset off
            mask = np.asarray(options["reset_mask"], dtype=bool)
            if mask.shape != (self.num_envs,):
                raise ValueError(f"options['reset_mask'] must have shape ({self.num_envs},)")
            for i in np.flatnonzero(mask):
                self._reset_one(int(i))
            self.finished &= ~mask
        else:
            self.next_sequential = np.arange(self.num_envs, dtype=np.int64)
            for i in range(self.num_envs):
                self._reset_one(i)
            self.finished[:] = False
        obs = self.arrays.observation(self.episode, self.t, self.mode, self.anchor, self.fallbacks)
        return obs, {"episode": self.episode.copy()}

    def _reset_one(self, i: int) -> None:
        rng = self._rngs[i]
        drawn = int(rng.integers(self.n_episodes))
        if self.config.episode_order == "sequential":
            self.episode[i] = self.next_sequential[i] % self.n_episodes
            self.next_sequential[i] += self.num_envs
        else:
            self.episode[i] = drawn
        self.uniforms[i] = rng.random(N_UNIFORMS)
        self._clear(i)

    def _clear(self, where: int | slice) -> None:
        """The sub-environments at ``where`` at slot 0: teleoperated, nothing counted yet."""
        self.t[where], self.mode[where], self.intention[where], self.d[where] = 0, TELE, -1, 1
        self.last_switch[where], self.anchor[where] = -1, -1
        for name in _COUNTERS:
            getattr(self, name)[where] = 0

    def _reset_to(self, options: dict[str, Any]) -> None:
        """Every sub-environment at the start of the given episode, with the given draws."""
        episodes = np.asarray(options["episodes"], dtype=np.int64)
        uniforms = np.asarray(options.get("uniforms"), dtype=np.float64)
        if episodes.shape != (self.num_envs,) or np.any(
            (episodes < 0) | (episodes >= self.n_episodes)
        ):
            raise ValueError(
                f"options['episodes'] must be {self.num_envs} episode indices in "
                f"[0, {self.n_episodes}), got shape {episodes.shape}"
            )
        if uniforms.shape != (self.num_envs, N_UNIFORMS):
            raise ValueError(
                f"options['uniforms'] must have shape ({self.num_envs}, {N_UNIFORMS}), "
                f"got {uniforms.shape}"
            )
        self.episode[:], self.uniforms[:] = episodes, uniforms
        self._clear(slice(None))

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        a = np.asarray(actions, dtype=np.int64).reshape(self.num_envs)
        if np.any((a < 0) | (a > 1)):
            raise ValueError("actions must be 0 (stay) or 1 (switch)")
        ar = self.arrays
        label = ar.labels[self.episode]
        reward = np.zeros(self.num_envs)
        terminated = np.zeros(self.num_envs, dtype=bool)
        last_row = ar.beliefs.shape[0] - 1
        # an episode does not change within a step: where it starts and ends, looked up once
        first_row, last_slot = ar.offsets[self.episode], ar.lengths[self.episode] - 1
        for sub in range(self.config.decision_interval):
            live = ~(terminated | self.finished)
            j = first_row + self.t
            if sub == 0:  # the action applies to the first slot; "stay" changes nothing after
                self._apply_switches(np.where(live, a, 0), j, label)
            reward += live * (self.mode == AUTO) * self.config.slot_reward
            self.d += live & (self.mode == TELE)
            self.t += live
            ended = live & (self.t == last_slot)
            terminated |= ended
            if self.config.error_detection:
                # a re-plan in the last slot still changes what the robot goes on to draw
                last = ended & ~self.arrays.rules.replans
                self._detect_errors(np.minimum(j + 1, last_row), label, ~live | last)
            if (terminated | self.finished).all():
                break
        obs = ar.observation(self.episode, self.t, self.mode, self.anchor, self.fallbacks)
        infos: dict[str, Any] = {"episode_done": terminated}
        if terminated.any():
            done = np.flatnonzero(terminated)
            reward[done] += self._finish(done, infos, obs)
            if not self.autoreset:
                self.finished |= terminated
                return obs, reward, terminated, np.zeros(self.num_envs, dtype=bool), infos
            for i in done:
                self._reset_one(int(i))
            obs[done] = ar.observation(
                self.episode[done],
                self.t[done],
                self.mode[done],
                self.anchor[done],
                self.fallbacks[done],
            )
        return obs, reward, terminated, np.zeros(self.num_envs, dtype=bool), infos

    def _apply_switches(self, a: np.ndarray, j: np.ndarray, label: np.ndarray) -> None:
        toggle = self.arrays.rules.toggles(a, self.mode)
        on = toggle & (self.mode == TELE)
        self.mode = np.where(toggle, 1 - self.mode, self.mode)
        guess = self.arrays.argmax[j]
        self.intention = np.where(on, guess, self.intention)
        self.last_switch = np.where(on, j, self.last_switch)
        self.anchor = np.where(on & (self.anchor < 0), j, self.anchor)
        self.switches += toggle
        self.wrong_switches += on & (guess != label)

    def _detect_errors(self, j: np.ndarray, label: np.ndarray, skip: np.ndarray) -> None:
        ar = self.arrays
        watched = (self.mode == AUTO) & ~skip
        if not watched.any():  # nothing autonomous: nothing can fire
            return
        fire = ar.rules.detection_fires(ar.beliefs[j], self.intention, watched, ar.leading[j])
        self.caught += fire & (self.intention != label)
        if self.arrays.rules.replans:  # a re-plan commits to an intention as a switch does
            self.intention = np.where(fire, self.arrays.argmax[j], self.intention)
            self.wrong_switches += fire & (self.intention != label)
            return
        self.mode[fire] = TELE
        self.fallbacks += fire
        self.anchor[fire] = -1

    def _finish(self, done: np.ndarray, infos: dict[str, Any], obs: np.ndarray) -> np.ndarray:
        ar = self.arrays
        ep, d = self.episode[done], self.d[done].astype(np.float64)
        last = ar.judged_switch(self.anchor[done], self.last_switch[done])
        p_o, success, task = ar.outcome(
            ep,
            d,
            self.anchor[done],
            self.last_switch[done],
            self.uniforms[done],
            self._wrong_count(done),
        )
        bonus = ar.bonus(ep, d, p_o, success)
        z = ar.lengths[ep]
        columns = {
            "episode": ep,
            "d": self.d[done],
            "Z": z,
            "load_reduction": 1.0 - d / z,
            "switches": self.switches[done],
            "fallbacks": self.fallbacks[done],
            "P_o": p_o,
            "success": success,
            "final_mode": self.mode[done],
            "switch_fraction": np.where(last >= 0, ar.switch_fraction[np.maximum(last, 0)], 1.0),
            "wrong_switches": self.wrong_switches[done],
            "caught_wrong_switches": self.caught[done],
            "bonus": bonus,
            "task_success": task,
        }
        for key, values in columns.items():
            full = np.zeros(self.num_envs, dtype=np.asarray(values).dtype)
            full[done] = values
            infos[key] = full
        infos["final_obs"] = obs.copy()
        return bonus

    def _wrong_count(self, done: np.ndarray) -> np.ndarray:
        """``ModeSwitchEnv._wrong_count`` for the finished sub-environments."""
        if not self.arrays.rules.replans:
            return self.wrong_switches[done]
        return self.wrong_switches[done] - self.caught[done]

    def get_state(self) -> dict[str, Any]:
        """Everything needed to continue exactly where this vector env is (for checkpoints)."""
        return {
            "arrays": {name: getattr(self, name).copy() for name in _STATE},
            "rngs": [rng.bit_generator.state for rng in self._rngs],
        }

    def set_state(self, state: dict[str, Any]) -> None:
        arrays = state["arrays"]
        for name in _STATE:
            if name == "finished" and name not in arrays:  # a checkpoint from before it
                self.finished = np.zeros(self.num_envs, dtype=bool)
                continue
            setattr(self, name, np.array(arrays[name]).copy())
        self._rngs = []
        for rng_state in state["rngs"]:
            rng = np.random.Generator(np.random.PCG64())
            rng.bit_generator.state = rng_state
            self._rngs.append(rng)
