"""The mode-switching MDP of the paper's section III-C as a Gymnasium environment.

One episode is one task trajectory. Slot 0 is always teleoperated; at decision index t
(t = 0 .. Z-2) the agent sees S(t) = [L(t) (K beliefs), T(t) (observation length), M(t) (mode)]
and its action (0 stay, 1 switch) sets the mode of slot t+1. The reward is the paper's equation:
1 for a slot in autonomous mode, 0 in teleoperation, plus (Z-d)/Z x 100 after the last slot when
the task completes (analytic: P_o > psi; sampled: this episode succeeded). Error detection: while
autonomous, when the belief L(t+1) moves away from the intention that was switched on (its
leader beats that intention by more than ``detection_margin``) the system falls back to
teleoperation. With ``decision_interval`` k > 1 the agent decides every k slots: one step covers
k slots (fewer at the end of the task), its action applies at the first, error detection still
runs every slot and the reward is the sum over the k slots. See docs/switching.md for every
choice the paper leaves open.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from modeswitch.switching.env_config import REWARDS, CompletionLike, EnvConfig
from modeswitch.switching.episodes import EpisodeTable
from modeswitch.switching.rules import AUTO, TELE

__all__ = [
    "AUTO",
    "N_UNIFORMS",
    "REWARDS",
    "TELE",
    "CompletionLike",
    "EnvArrays",
    "EnvConfig",
    "ModeSwitchEnv",
    "episode_summary",
]

N_UNIFORMS = 3  # per episode: which regime decides the outcome, tele draw, completion draw


class EnvArrays:
    """Everything a step or an episode end looks up, precomputed per slot of every episode.

    Index j = offsets[i] + t addresses decision index t of episode i. A switch to autonomy at
    decision t leaves t+1 slots observed, so its observation fraction is x = (t+1)/Z.
    """

    def __init__(self, table: EpisodeTable, completion: CompletionLike, config: EnvConfig) -> None:
        self.table, self.config = table, config
        self.beliefs = np.clip(table.beliefs, 0.0, 1.0).astype(np.float32)
        self.offsets = table.offsets
        self.lengths = table.lengths
        self.labels = table.labels
        self.n_classes = table.n_classes
        self.argmax = np.argmax(self.beliefs, axis=1)
        self.leading = self.beliefs.max(axis=1)  # float32, as detection_fires computes it
        self.reference_length = float(config.reference_length or table.mean_length)
        self.rules = config.rules(self.reference_length)
        episode_of_slot = np.repeat(np.arange(table.n_episodes), self.lengths)
        slot = np.arange(self.beliefs.shape[0]) - self.offsets[episode_of_slot]
        self.switch_fraction = (slot + 1) / self.lengths[episode_of_slot]
        self.completion = completion
        self.form = getattr(completion, "form", "paper")
        self.confidence = self.beliefs.max(axis=1).astype(np.float64)
        self.p_mu = float(completion.teleoperation_success)
        self.completion_fail_at = np.asarray(
            completion.eps_t(self.switch_fraction), dtype=np.float64
        )
        self.completion_ok_at = self._measured_completion(table, episode_of_slot)
        self.link_success = (1.0 - float(completion.eps_d)) * (1.0 - float(completion.eps_q))
        self.rho = float(completion.rho)

    def _measured_completion(
        self, table: EpisodeTable, episode_of_slot: np.ndarray
    ) -> np.ndarray | None:
        """Closed-loop result at the largest grid fraction <= x (False below the grid)."""
        if table.completion_ok is None or table.completion_grid is None:
            return None
        col = np.searchsorted(table.completion_grid, self.switch_fraction + 1e-9, side="right") - 1
        ok = table.completion_ok[episode_of_slot, np.maximum(col, 0)]
        return np.where(col >= 0, ok, False)

    def time_feature(self, t: np.ndarray) -> np.ndarray:
        """T for decision indices t: t+1 slots observed (``SwitchRules.time``)."""
        return self.rules.time(np.asarray(t) + 1)

    def observation(
        self,
        episode: np.ndarray,
        t: np.ndarray,
        mode: np.ndarray,
        anchor: np.ndarray | None = None,
        fallbacks: np.ndarray | None = None,
    ) -> np.ndarray:
        """Observation rows [L(t), T(t), M(t)] (and, with ``observe_switch``, T at the judged
        switch, from the flat indices ``anchor``, -1 for none) for arrays of episodes, decision
        indices and modes."""
        j = self.offsets[episode] + t
        columns = [self.rules.observation(self.beliefs[j], t + 1, mode, fallbacks)]
        if self.config.observe_switch:
            anchor = np.full(t.shape, -1) if anchor is None else anchor
            judged = self.time_feature(np.maximum(anchor - self.offsets[episode], 0))
            columns.append(np.where(anchor >= 0, judged, 0.0).astype(np.float32)[:, None])
        return np.concatenate(columns, axis=1)

    def observation_space(self) -> gym.spaces.Box:
        k = self.n_classes
        high_t = (
            float(self.lengths.max()) * 10
            if self.config.time_feature == "slots"
            else self.config.max_time_feature
        )
        extra = ([1.0] if self.config.observe_fallback else []) + (
            [high_t] if self.config.observe_switch else []
        )
        high = np.concatenate([np.ones(k), [high_t, 1.0], extra]).astype(np.float32)
        return gym.spaces.Box(np.zeros_like(high), high, dtype=np.float32)

    def outcome(
        self,
        episode: np.ndarray,
        d: np.ndarray,
        anchor: np.ndarray,
        last_switch: np.ndarray,
        uniforms: np.ndarray,
        wrong_switches: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """P_o (analytic), success (sampled) and task success at the end of episodes.

        d tele slots; ``anchor`` the flat index of the first switch to autonomy since the last
        error-detection fallback (-1 when the episode ended teleoperated after a fallback, or
        never switched); ``last_switch`` the last switch to autonomy (-1: never);
        ``uniforms`` (n, 3) the episode's pre-drawn U(0, 1) numbers; ``wrong_switches`` how
        many switches went to a wrong intention (without it, whether the intention at the judged
        switch is wrong).

        P_o is the completion model's at the judged switch (with the leading belief there as
        the confidence), knowing nothing of this episode's outcome. Task success is what a
        closed-loop session of this episode succeeds with, in expectation over the operator's
        and the network's draws: with the corrected model zero after any wrong switch (its ink
        stays on the paper, docs/switching.md), else the teleoperated part's success times the
        completion's (measured per episode when the table has it, else 1 - eps_t(x)). Success
        is one draw of it (the paper form keeps its own: a caught wrong switch is a success).
        """
        z = self.lengths[episode].astype(np.float64)
        p_tele = d / z
        switched = last_switch >= 0
        js = self.judged_switch(anchor, last_switch)
        jc = np.maximum(js, 0)
        p_o = np.where(
            switched,
            self.completion.success_probability(
                p_tele, self.switch_fraction[jc], self.confidence[jc]
            ),
            self.p_mu,
        )
        packet = self.config.network_errors == "packet"
        tele_success = self.rho * self.link_success**d if packet else np.full(d.shape, self.p_mu)
        if self.completion_ok_at is not None:
            completes = self.completion_ok_at[jc].astype(np.float64)
        else:
            completes = 1.0 - self.completion_fail_at[jc]
        right = self.argmax[jc] == self.labels[episode]
        if self.form == "paper":
            return (
                p_o,
                *self._paper_outcome(
                    switched & (anchor < 0),
                    switched,
                    right,
                    p_tele,
                    tele_success,
                    completes,
                    uniforms,
                ),
            )
        # Without the count, the judged switch's intention decides (earlier caught ones unseen).
        wrong = ~right if wrong_switches is None else np.asarray(wrong_switches) > 0
        autonomous = np.where(switched & (anchor >= 0), completes, 1.0)
        # The operator slips in the teleoperated share P_t; packet losses count once per packet.
        teleoperated = (
            (1.0 - p_tele * (1.0 - self.rho)) * self.link_success**d
            if packet
            else 1.0 - p_tele * (1.0 - tele_success)
        )
        task = np.where(wrong, 0.0, teleoperated * autonomous)
        task = np.where(switched, task, tele_success)
        return p_o, uniforms[:, 0] < task, task

    @staticmethod
    def _paper_outcome(
        by_fallback: np.ndarray,
        switched: np.ndarray,
        right: np.ndarray,
        p_tele: np.ndarray,
        tele_success: np.ndarray,
        completes: np.ndarray,
        uniforms: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The paper's regimes: teleoperation decides with probability P_t, else autonomy,
        where a caught wrong intention counts as completed."""
        auto_p = np.where(by_fallback, 1.0, right * completes)
        task = np.where(switched, p_tele * tele_success + (1.0 - p_tele) * auto_p, tele_success)
        tele_ok = uniforms[:, 1] < tele_success
        auto_ok = by_fallback | (right & (uniforms[:, 2] >= 1.0 - completes))
        success = np.where(switched & ~(uniforms[:, 0] < p_tele), auto_ok, tele_ok)
        return success, task

    def judged_switch(self, anchor: np.ndarray, last_switch: np.ndarray) -> np.ndarray:
        return np.where(anchor >= 0, anchor, last_switch)

    def bonus(
        self, episode: np.ndarray, d: np.ndarray, p_o: np.ndarray, success: np.ndarray
    ) -> np.ndarray:
        if self.config.reward == "constrained":
            return np.zeros(episode.shape)
        z = self.lengths[episode].astype(np.float64)
        earned = p_o > self.config.psi if self.config.outcome == "analytic" else success
        return np.where(earned, self.config.bonus_scale * (z - d) / z, -self.config.miss_penalty)


class ModeSwitchEnv(gym.Env):
    """One teleoperation task per episode; see the module docstring and docs/switching.md.

    Written slot by slot in plain Python as the reference for ``ModeSwitchVectorEnv``.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(
        self,
        table: EpisodeTable,
        completion: CompletionLike,
        config: EnvConfig | None = None,
        *,
        episode_offset: int = 0,
        episode_stride: int = 1,
        arrays: EnvArrays | None = None,
        **options: Any,
    ) -> None:
        config = replace(config or EnvConfig(), **options) if options else (config or EnvConfig())
        self.arrays = arrays if arrays is not None else EnvArrays(table, completion, config)
        self.config = self.arrays.config
        self.observation_space = self.arrays.observation_space()
        self.action_space = gym.spaces.Discrete(2)
        self._next_sequential = episode_offset
        self._stride = episode_stride
        self._episode = -1

    @property
    def n_episodes(self) -> int:
        return int(self.arrays.labels.shape[0])

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._episode = self._choose_episode(options)
        self._uniforms = self.np_random.random(N_UNIFORMS)
        self._t, self._mode, self._intention, self._d = 0, TELE, -1, 1
        self._last_switch, self._anchor = -1, -1
        self._switches = self._fallbacks = self._wrong_switches = self._caught = 0
        self._z = int(self.arrays.lengths[self._episode])
        return self._obs(), {"episode": self._episode, "slots": 1, "Z": self._z}

    def _choose_episode(self, options: dict[str, Any] | None) -> int:
        drawn = int(self.np_random.integers(self.n_episodes))
        if options and "episode" in options:
            return int(options["episode"]) % self.n_episodes
        if self.config.episode_order == "sequential":
            episode = self._next_sequential % self.n_episodes
            self._next_sequential += self._stride
            return episode
        return drawn

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._episode < 0:
            raise RuntimeError("call reset() before step()")
        a = int(action)
        if a not in (0, 1):
            raise ValueError(f"action must be 0 (stay) or 1 (switch), got {action!r}")
        reward, terminated = 0.0, False
        slot_modes, slot_fallbacks = [], []
        for sub in range(self.config.decision_interval):
            j = int(self.arrays.offsets[self._episode]) + self._t
            if sub == 0 and self.arrays.rules.toggles(np.array([a]), np.array([self._mode]))[0]:
                self._toggle_mode(j)
            slot_modes.append(self._mode)
            reward += self.config.slot_reward if self._mode == AUTO else 0.0
            self._d += self._mode == TELE
            self._t += 1
            terminated = self._t == self._z - 1
            fallbacks = self._fallbacks
            # a re-plan in the last slot still changes what the robot goes on to draw
            last_counts = not terminated or self.arrays.rules.replans
            if last_counts and self._mode == AUTO and self.config.error_detection:
                self._detect_error(j + 1)
            slot_fallbacks.append(self._fallbacks > fallbacks)
            if terminated:
                break
        # slot_modes: the mode of each covered slot t+1 as the action left it, before error
        # detection acts; slot_fallbacks: whether detection fired after that slot.
        info: dict[str, Any] = {
            "slots": self._t + 1,
            "mode": self._mode,
            "slot_modes": slot_modes,
            "slot_fallbacks": slot_fallbacks,
        }
        obs = self._obs()
        if terminated:
            reward += self._finish(info)
            self._episode = -1
        return obs, reward, terminated, False, info

    def _toggle_mode(self, j: int) -> None:
        self._switches += 1
        if self._mode == AUTO:
            self._mode = TELE
            return
        self._mode = AUTO
        self._intention = int(self.arrays.argmax[j])
        self._last_switch = j
        if self._anchor < 0:
            self._anchor = j
        self._wrong_switches += self._intention != int(self.arrays.labels[self._episode])

    def _detect_error(self, j: int) -> None:
        fires = self.arrays.rules.detection_fires(
            self.arrays.beliefs[j][None, :], np.array([self._intention]), np.array([True])
        )
        if not fires[0]:
            return
        label = int(self.arrays.labels[self._episode])
        self._caught += self._intention != label
        if self.arrays.rules.replans:  # a re-plan commits to an intention as a switch does
            self._intention = int(self.arrays.argmax[j])
            self._wrong_switches += self._intention != label
            return
        self._mode = TELE
        self._fallbacks += 1
        self._anchor = -1

    def _finish(self, info: dict[str, Any]) -> float:
        ep = np.array([self._episode])
        d = np.array([float(self._d)])
        p_o, success, task = self.arrays.outcome(
            ep,
            d,
            np.array([self._anchor]),
            np.array([self._last_switch]),
            self._uniforms[None, :],
            np.array([self._wrong_count()]),
        )
        bonus = float(self.arrays.bonus(ep, d, p_o, success)[0])
        last = self._anchor if self._anchor >= 0 else self._last_switch
        info.update(
            episode_summary(
                episode=self._episode,
                d=self._d,
                z=self._z,
                switches=self._switches,
                fallbacks=self._fallbacks,
                p_o=float(p_o[0]),
                success=bool(success[0]),
                final_mode=self._mode,
                switch_fraction=float(self.arrays.switch_fraction[last]) if last >= 0 else 1.0,
                wrong_switches=self._wrong_switches,
                caught=self._caught,
                bonus=bonus,
                task_success=float(task[0]),
            )
        )
        return bonus

    def _wrong_count(self) -> int:
        """Switches the outcome counts as wrong: every one on a wrong intention, or with
        re-planning those no re-plan corrected (the one the task ended on, or one the policy
        handed back: its ink stays)."""
        if not self.arrays.rules.replans:
            return self._wrong_switches
        return self._wrong_switches - self._caught

    def _obs(self) -> np.ndarray:
        return self.arrays.observation(
            np.array([self._episode]),
            np.array([self._t]),
            np.array([self._mode]),
            np.array([self._anchor]),
            np.array([self._fallbacks]),
        )[0]


def episode_summary(
    *,
    episode: int,
    d: int,
    z: int,
    switches: int,
    fallbacks: int,
    p_o: float,
    success: bool,
    final_mode: int,
    switch_fraction: float,
    wrong_switches: int,
    caught: int,
    bonus: float,
    task_success: float,
) -> dict[str, Any]:
    """The info a finished episode reports (the vector env reports the same keys as arrays)."""
    return {
        "episode": episode,
        "d": d,
        "Z": z,
        "load_reduction": 1.0 - d / z,
        "switches": switches,
        "fallbacks": fallbacks,
        "P_o": p_o,
        "success": success,
        "final_mode": final_mode,
        "switch_fraction": switch_fraction,
        "wrong_switches": wrong_switches,
        "caught_wrong_switches": caught,
        "bonus": bonus,
        "task_success": task_success,
    }
