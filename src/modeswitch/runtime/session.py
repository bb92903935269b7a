"""Simulated teleoperation sessions: conventional teleoperation against the proposed framework.

Both systems meet the same operators (one ``OperatorSkill`` draw per episode) and the same
network (a ``PacketChannel`` seeded per episode, which draws loss and jitter every slot whether
or not a packet is sent, so slot t has the same fate in both systems). The control loop
(``pipeline.run_control_loop``) produces each session's joint targets; the robot's execution of
them (PyBullet or an injected executor) happens after the loop, since the targets do not depend
on robot feedback. A task succeeds when the executed pen path passes ``check_completion``
against the recorded path and no operator error reached the robot. See docs/runtime.md.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from modeswitch.atomic import save_figure
from modeswitch.completion import CompletionModel, teleoperation_success
from modeswitch.data import Dataset, Episode
from modeswitch.errors import ModeswitchError
from modeswitch.runtime.cell import TracePool, analyse_cell
from modeswitch.runtime.network import (
    BernoulliLoss,
    ChannelConfig,
    GilbertElliottLoss,
    PacketChannel,
    binomial_interval,
    uniform_jitter,
)
from modeswitch.runtime.operators import EpisodeOperator, OperatorErrors, OperatorSkill
from modeswitch.runtime.pipeline import (
    AUTO,
    FAILSAFE_KINDS,
    TELE,
    ControlResult,
    Policy,
    Predictor,
    RuntimeConfig,
    joint_rows,
    run_control_loop,
)
from modeswitch.switching.baselines import conventional_policy
from modeswitch.switching.rules import FALLBACK_EVENTS, judged_switch
from modeswitch.trajectory.criteria import LetterJudge, TaskCheck
from modeswitch.trajectory.execution import CompletionCheck, CompletionTolerance, Execution
from modeswitch.trajectory.execution import check_completion as _check_completion
from modeswitch.trajectory.ink import Ink

SYSTEMS = ("conventional", "proposed")
BITS_PER_SLOT = 256
# session executor: (episode, joint targets (S, joints)) -> Execution of the whole task
SessionExecutor = Callable[[Episode, np.ndarray], Execution]
PathClassifier = Callable[[np.ndarray], str]


class SessionError(ModeswitchError, ValueError):
    """A session input that does not fit (a ``ValueError`` too)."""


@dataclass(frozen=True)
class SessionModels:
    """The models a session runs: ``recogniser`` has ``stream(n)`` (an IntentRecognizer),
    ``policy`` maps observations (n, K+2) to actions, ``predictor`` predicts remainders."""

    recogniser: Any
    policy: Policy
    predictor: Predictor | None
    classes: tuple[str, ...]


def channel_config(
    loss: float,
    burst: float | None = None,
    latency: int = 0,
    jitter: int = 0,
    delay_bound: int | None = None,
) -> ChannelConfig:
    """Independent loss (``burst`` None or 1) or Gilbert-Elliott loss with that mean burst."""
    if burst is not None and burst > 1 and 0 < loss < 1:
        model: BernoulliLoss | GilbertElliottLoss = GilbertElliottLoss.from_mean(loss, burst)
    else:
        model = BernoulliLoss(loss)
    return ChannelConfig(
        loss=model,
        latency_slots=latency,
        jitter_pmf=uniform_jitter(jitter),
        delay_bound_slots=delay_bound,
    )


def episode_seed(seed: int, index: int) -> int:
    """The network seed of data-set episode ``index``: the same for both systems."""
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0])


class PandaSessionExecutor:
    """Executes a whole task's joint targets on the PyBullet Panda from the episode's recorded
    start state; contact is a pen-paper normal force above ``contact_threshold_n``. The writer
    is created on first use, so the object can be sent to worker processes."""

    def __init__(self, channels: Sequence[str], contact_threshold_n: float = 0.5) -> None:
        self.channels = tuple(channels)
        self.q_rows, self.v_rows = joint_rows(self.channels, "q"), joint_rows(self.channels, "v")
        if self.q_rows is None or len(self.q_rows) != 7:
            raise SessionError(
                f"the Panda executor needs channels q1..q7, got {list(self.channels)}"
            )
        self.contact_threshold_n = contact_threshold_n
        self._writer: Any = None

    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "_writer": None}

    def __call__(self, episode: Episode, q_targets: np.ndarray) -> Execution:
        if self._writer is None:
            from modeswitch.testbed.panda import PandaWriter

            self._writer = PandaWriter()
        q_start = episode.k[self.q_rows, 0]
        v_start = episode.k[self.v_rows, 0] if self.v_rows else np.zeros(7)
        record = self._writer.execute(q_start, v_start, np.asarray(q_targets))
        return Execution(
            ee=np.asarray(record.tip).T,
            pen_contact=np.asarray(record.contact_force) > self.contact_threshold_n,
        )


@dataclass
class SystemRun:
    """One system's sessions: control results, executions, checks, success per episode
    (``success``: by the session's criterion; ``success_strict``: by ``strict``)."""

    results: list[ControlResult]
    executions: list[Execution]
    checks: list[CompletionCheck]
    operator_error_reached: np.ndarray
    success: np.ndarray
    criterion: str = "strict"
    success_strict: np.ndarray | None = None
    task_checks: list[TaskCheck] | None = None


@dataclass
class SessionReport:
    """What ``run_sessions`` measured; ``summary`` is JSON-ready."""

    indices: np.ndarray
    classes: tuple[str, ...]
    episodes: list[Episode]
    errors: OperatorErrors
    runs: dict[str, SystemRun]
    summary: dict[str, Any] = field(default_factory=dict)


def run_sessions(
    dataset: Dataset,
    indices: Sequence[int] | np.ndarray,
    models: SessionModels,
    executor: SessionExecutor,
    *,
    network: ChannelConfig | None = None,
    skill: OperatorSkill | None = None,
    runtime: RuntimeConfig | None = None,
    completion: CompletionModel | None = None,
    classifier: PathClassifier | None = None,
    tolerance: CompletionTolerance | None = None,
    letters: LetterJudge | None = None,
    seed: int = 0,
    batch_size: int = 64,
    workers: int = 1,
    bits_per_slot: int = BITS_PER_SLOT,
    cell_bandwidth_hz: float = 20e6,
    progress: bool = True,
) -> SessionReport:
    """Sessions of both systems on episodes ``indices`` of ``dataset`` (module docstring).

    ``letters``: a fitted ``LetterJudge``; success is then judged by the ``task`` criterion
    (the whole executed letter is a legible instance of the episode's letter) and ``strict``
    is reported beside it; without it ``strict`` is the criterion."""
    index = _check_inputs(dataset, indices, models)
    network = network or ChannelConfig()
    skill = skill or OperatorSkill()
    runtime = runtime or RuntimeConfig(stall_budget_s=math.inf)
    episodes = [dataset.episodes[int(i)] for i in index]
    errors = skill.draw(episodes, np.random.default_rng(seed))
    operators = [
        EpisodeOperator(e, dataset.channels, errors[j], skill) for j, e in enumerate(episodes)
    ]
    seeds = [episode_seed(seed, int(i)) for i in index]
    cache: dict[tuple[int, str], Execution] = {}
    bar = tqdm(total=2 * len(episodes), desc="sessions", unit="session", disable=not progress)
    runs = {}
    for system in SYSTEMS:
        policy = conventional_policy if system == "conventional" else models.policy
        results = _control(
            operators, seeds, network, models, policy, dataset.channels, runtime, batch_size
        )
        executions = _execute(episodes, results, executor, cache, workers, bar)
        runs[system] = _judge(operators, results, executions, classifier, tolerance, letters)
    bar.close()
    report = SessionReport(index, tuple(dataset.classes), episodes, errors, runs)
    report.summary = summarise(
        report, network, skill, completion, bits_per_slot, cell_bandwidth_hz, seed
    )
    return report


def _check_inputs(dataset: Dataset, indices: Any, models: SessionModels) -> np.ndarray:
    index = np.asarray(indices, dtype=np.int64).reshape(-1)
    if index.size == 0:
        raise SessionError("no episodes to run: the episode selection is empty")
    if np.any(index < 0) or np.any(index >= len(dataset)):
        raise SessionError(f"episode indices must lie in 0..{len(dataset) - 1}")
    if not dataset.has_ee:
        raise SessionError(
            "sessions need a data set with end-effector paths (the success "
            "check compares pen paths)"
        )
    if tuple(models.classes) != tuple(dataset.classes):
        raise SessionError(
            f"the models' classes {list(models.classes)} differ from the data "
            f"set's {list(dataset.classes)}"
        )
    return index


def _control(
    operators: list[EpisodeOperator],
    seeds: list[int],
    network: ChannelConfig,
    models: SessionModels,
    policy: Policy,
    channels: Sequence[str],
    runtime: RuntimeConfig,
    batch_size: int,
) -> list[ControlResult]:
    out: list[ControlResult] = []
    for start in range(0, len(operators), batch_size):
        batch = operators[start : start + batch_size]
        links = [PacketChannel(network, seed=s) for s in seeds[start : start + batch_size]]
        out.extend(
            run_control_loop(
                [op.commands for op in batch],
                links,
                models.recogniser.stream(len(batch)),
                policy,
                models.predictor,
                channels,
                len(models.classes),
                runtime,
            )
        )
    return out


def _execute(
    episodes: list[Episode],
    results: list[ControlResult],
    executor: SessionExecutor,
    cache: dict[tuple[int, str], Execution],
    workers: int,
    bar: tqdm,
) -> list[Execution]:
    """Executions, reusing identical target sequences (conventional and proposed often agree)."""
    keys = [
        (j, hashlib.sha1(np.ascontiguousarray(r.q_targets).tobytes()).hexdigest())
        for j, r in enumerate(results)
    ]
    todo = sorted({k for k in keys if k not in cache})
    if workers > 1 and len(todo) > 1:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(min(workers, len(todo))) as pool:
            done = pool.map(
                executor, [episodes[j] for j, _ in todo], [results[j].q_targets for j, _ in todo]
            )
            for key, execution in zip(todo, done, strict=True):
                cache[key] = execution
                bar.update()
    else:
        for key in todo:
            cache[key] = executor(episodes[key[0]], results[key[0]].q_targets)
            bar.update()
    bar.update(len(keys) - len(todo))
    return [cache[k] for k in keys]


def _judge(
    operators: list[EpisodeOperator],
    results: list[ControlResult],
    executions: list[Execution],
    classifier: PathClassifier | None,
    tolerance: CompletionTolerance | None,
    letters: LetterJudge | None,
) -> SystemRun:
    checks, reached = [], []
    for op, result, execution in zip(operators, results, executions, strict=True):
        episode = op.episode
        checks.append(
            _check_completion(
                episode.ee[:, :0],
                execution,
                episode.ee,
                episode.label,
                episode.pen_down,
                classifier,
                tolerance,
            )
        )
        reached.append(op.error_reaches_robot(result.executed_command))
    reached_arr = np.asarray(reached, dtype=bool)
    strict = np.array([c.success for c in checks], dtype=bool) & ~reached_arr
    if letters is None:
        return SystemRun(results, executions, checks, reached_arr, strict, "strict", strict)
    task_checks = [
        letters.judge(Ink.from_path(x.ee, x.pen_contact), op.episode.label)
        for op, x in zip(operators, executions, strict=True)
    ]
    task = np.array([c.success for c in task_checks], dtype=bool) & ~reached_arr
    return SystemRun(results, executions, checks, reached_arr, task, "task", strict, task_checks)


# ------------------------------------------------------------------------------------ summary


def summarise(
    report: SessionReport,
    network: ChannelConfig,
    skill: OperatorSkill,
    completion: CompletionModel | None,
    bits_per_slot: int,
    cell_bandwidth_hz: float,
    seed: int,
) -> dict[str, Any]:
    eps_d = float(network.loss.mean_loss_rate)
    eps_q = float(network.delay_violation_probability)
    systems = {}
    for name, run in report.runs.items():
        systems[name] = _system_summary(report, run, bits_per_slot)
        systems[name]["analytic_p_o"] = _analytic(name, run, completion, skill.rho, eps_d, eps_q)
    conv, prop = systems["conventional"], systems["proposed"]
    pools = {name: _trace_pool(run.results) for name, run in report.runs.items()}
    cell = analyse_cell(
        pools["proposed"], pools["conventional"], total_bandwidth_hz=cell_bandwidth_hz
    ).to_dict()
    cell.update(_successful_operators(cell, conv["success_rate"], prop["success_rate"]))
    return {
        "episodes": len(report.episodes),
        "indices": report.indices.tolist(),
        "seed": seed,
        "criterion": report.runs["proposed"].criterion,
        "rho": skill.rho,
        "operator_failures": int(report.errors.failed.sum()),
        "network": {
            "loss_model": type(network.loss).__name__,
            "mean_loss_rate": eps_d,
            "latency_slots": network.latency_slots,
            "max_jitter_slots": len(network.jitter_pmf) - 1,
            "delay_bound_slots": network.delay_bound_slots,
            "eps_q": eps_q,
        },
        "systems": systems,
        "load_reduction": 1.0 - prop["comm_load"] / conv["comm_load"] if conv["comm_load"] else 0.0,
        "cell": cell,
    }


def _successful_operators(
    cell: dict[str, Any], conventional_success: float, proposed_success: float
) -> dict[str, Any]:
    """Operators a cell sustains whose tasks also succeed: sustained operators times each
    system's measured success rate (a cell full of failing tasks serves no one)."""
    conv = cell["conventional"]["max_operators"] * conventional_success
    prop = cell["switching"]["max_operators"] * proposed_success
    return {
        "successful_operators": {"conventional": conv, "switching": prop},
        "successful_gain": prop / conv if conv > 0 else None,
    }


def _system_summary(report: SessionReport, run: SystemRun, bits_per_slot: int) -> dict[str, Any]:
    n = len(run.results)
    sent = sum(r.packets_sent for r in run.results)
    slots = sum(r.slots for r in run.results)
    delivered = sum(int((r.sent & r.delivered).sum()) for r in run.results)
    successes = int(run.success.sum())
    low, high = binomial_interval(successes, n, z=1.96)
    delays, undetected, wrong = _detection_delays(report, run)
    counts = {
        kind: sum(1 for r in run.results for e in r.events if e.kind == kind)
        for kind in ("switch", "switch_back", "detection_fallback", *FAILSAFE_KINDS)
    }
    return {
        "packets_sent": int(sent),
        "slots": int(slots),
        "comm_load": sent / slots,
        "bits_per_slot": sent / slots * bits_per_slot,
        "packets_delivered": int(delivered),
        "measured_loss_rate": 1 - delivered / sent if sent else 0.0,
        "criterion": run.criterion,
        "success_rate": successes / n,
        "success_ci95": [low, high],
        "successes": successes,
        "success_rate_strict": float(np.mean(run.success_strict))
        if run.success_strict is not None
        else successes / n,
        "path_failures": int(sum(not c.success for c in run.checks)),
        "letter_failures": None
        if run.task_checks is None
        else int(sum(not c.success for c in run.task_checks)),
        "operator_errors_reaching_robot": int(run.operator_error_reached.sum()),
        "switches_per_episode": counts["switch"] / n,
        "fallbacks_per_episode": (counts["detection_fallback"] + counts["switch_back"]) / n,
        "failsafe_events": {k: counts[k] for k in FAILSAFE_KINDS},
        "lost_switch_commands": _lost_switches(run.results),
        "wrong_switches": wrong,
        "wrong_switches_undetected": undetected,
        "detection_delay_slots_mean": float(np.mean(delays)) if delays else None,
        "detection_delay_slots_median": float(np.median(delays)) if delays else None,
        "teleoperated_fraction": float(np.mean([np.mean(r.mode == TELE) for r in run.results])),
    }


def _detection_delays(report: SessionReport, run: SystemRun) -> tuple[list[int], int, int]:
    """Slots from each switch (or re-plan) on a wrong intention to the next return to
    teleoperation or re-plan; a re-plan commits to an intention as a switch does."""
    back = {"switch_back", "detection_fallback", *FAILSAFE_KINDS}
    delays, undetected, wrong = [], 0, 0
    for episode, result in zip(report.episodes, run.results, strict=True):
        label = report.classes.index(episode.label)
        pending: int | None = None
        for event in result.events:
            if event.kind in back | {"replan"} and pending is not None:
                delays.append(event.slot - pending)
                pending = None
            if event.kind in ("switch", "replan"):
                intention = int(result.intention[event.slot])
                pending = event.slot if intention != label else None
                wrong += intention != label
        undetected += pending is not None
    return delays, undetected, wrong


def _lost_switches(results: list[ControlResult]) -> int:
    """Switch commands lost with every repeat of them (the packets sent in autonomous mode
    right after the switch)."""
    lost = 0
    for r in results:
        for e in r.events:
            if e.kind != "switch" or not r.sent[e.slot]:
                continue
            end = e.slot + 1
            while end < r.slots and r.mode[end] == AUTO and r.sent[end]:
                end += 1
            lost += not r.delivered[e.slot : end].any()
    return lost


def _analytic(
    name: str,
    run: SystemRun,
    completion: CompletionModel | None,
    rho: float,
    eps_d: float,
    eps_q: float,
) -> float | None:
    """The completion model's P_o at this network and rho, from each session's teleoperated
    share and judged switch (``switching.rules.judged_switch``: the slot and the leading belief
    there), the same rule the agent was trained with."""
    if name == "conventional":
        return float(teleoperation_success(eps_q, eps_d, rho))
    if completion is None:
        return None
    model = replace(completion, rho=rho, eps_d=eps_d, eps_q=eps_q)
    values = []
    for r in run.results:
        # A fail-safe event while already teleoperated hands nothing back (training never sees
        # one), so only those that ended autonomy restart the judged switch.
        switch = judged_switch(
            (e.slot, e.kind)
            for e in r.events
            if e.kind not in FALLBACK_EVENTS or (e.slot < r.slots and r.mode[e.slot] == AUTO)
        )
        if switch < 0 or switch >= r.slots:
            values.append(model.teleoperation_success)
            continue
        p_tele = float(np.mean(r.mode == TELE))
        x = (switch + 1) / r.slots
        values.append(float(model.success_probability(p_tele, x, float(r.beliefs[switch].max()))))
    return float(np.mean(values))


def _trace_pool(results: list[ControlResult]) -> TracePool:
    return TracePool.from_traces([r.sent for r in results])


# ------------------------------------------------------------------------------------- sweeps


def _sweep(
    values: Sequence[float], make_run: Callable[[float], SessionReport], name: str, progress: bool
) -> dict[str, Any]:
    out: dict[str, Any] = {name: [float(v) for v in values]}
    per_system: dict[str, dict[str, list[Any]]] = {
        s: {"success": [], "ci95_low": [], "ci95_high": [], "analytic_p_o": [], "comm_load": []}
        for s in SYSTEMS
    }
    for value in tqdm(values, desc=f"sweep over {name}", unit="point", disable=not progress):
        summary = make_run(float(value)).summary
        for s in SYSTEMS:
            row = summary["systems"][s]
            per_system[s]["success"].append(row["success_rate"])
            per_system[s]["ci95_low"].append(row["success_ci95"][0])
            per_system[s]["ci95_high"].append(row["success_ci95"][1])
            per_system[s]["analytic_p_o"].append(row["analytic_p_o"])
            per_system[s]["comm_load"].append(row["comm_load"])
        out["episodes"] = summary["episodes"]
    out.update(per_system)
    return out


def success_vs_loss(
    dataset: Dataset,
    indices: Sequence[int] | np.ndarray,
    models: SessionModels,
    executor: SessionExecutor,
    losses: Sequence[float] = (0.0, 0.01, 0.1, 0.3, 0.5),
    *,
    rho: float = 0.85,
    burst: float | None = None,
    png: str | Path | None = None,
    progress: bool = True,
    **session: Any,
) -> dict[str, Any]:
    """Measured success of both systems against the packet loss probability (the measured
    counterpart of the paper's fig. 8), with 95 % Wilson intervals and the analytic P_o."""
    skill = replace(session.pop("skill", None) or OperatorSkill(), rho=rho)

    def run(loss: float) -> SessionReport:
        return run_sessions(
            dataset,
            indices,
            models,
            executor,
            network=channel_config(loss, burst),
            skill=skill,
            progress=False,
            **session,
        )

    out = _sweep(losses, run, "loss", progress)
    out["rho"] = rho
    if png is not None:
        plot_sweep(out, "loss", png, xlabel="packet loss probability")
    return out


def success_vs_rho(
    dataset: Dataset,
    indices: Sequence[int] | np.ndarray,
    models: SessionModels,
    executor: SessionExecutor,
    rhos: Sequence[float] = (0.5, 0.7, 0.85, 1.0),
    *,
    loss: float = 1e-5,
    png: str | Path | None = None,
    progress: bool = True,
    **session: Any,
) -> dict[str, Any]:
    """Measured success of both systems against the operator coefficient rho (fig. 9)."""
    base = session.pop("skill", None) or OperatorSkill()
    network = session.pop("network", None) or channel_config(loss)

    def run(rho: float) -> SessionReport:
        return run_sessions(
            dataset,
            indices,
            models,
            executor,
            network=network,
            skill=replace(base, rho=rho),
            progress=False,
            **session,
        )

    out = _sweep(rhos, run, "rho", progress)
    out["loss"] = float(network.loss.mean_loss_rate)
    if png is not None:
        plot_sweep(out, "rho", png, xlabel="operator coefficient rho")
    return out


def plot_sweep(sweep: dict[str, Any], key: str, path: str | Path, xlabel: str = "") -> None:
    """Measured success (points, 95 % intervals) beside the analytic P_o (lines), both systems."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    x = np.asarray(sweep[key], dtype=float)
    for system, colour in zip(SYSTEMS, ("tab:red", "tab:blue"), strict=True):
        row = sweep[system]
        y = np.asarray(row["success"])
        err = np.abs(np.stack([y - row["ci95_low"], np.asarray(row["ci95_high"]) - y]))
        ax.errorbar(
            x,
            y,
            yerr=err,
            fmt="o",
            color=colour,
            capsize=3,
            label=f"{system}, measured ({sweep['episodes']} episodes)",
        )
        analytic = [np.nan if v is None else v for v in row["analytic_p_o"]]
        ax.plot(x, analytic, "-", color=colour, alpha=0.7, label=f"{system}, analytic P_o")
    ax.set_xlabel(xlabel or key)
    ax.set_ylabel("task success")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save_figure(fig, path)
    plt.close(fig)


def plot_timeline(
    report: SessionReport, path: str | Path, episode: int = 0, system: str = "proposed"
) -> None:
    """One session: mode, packets sent and lost, beliefs L(t), pen path executed vs true."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if system not in report.runs or not 0 <= episode < len(report.episodes):
        raise SessionError(
            f"no session {system!r} #{episode} in this report ({len(report.episodes)} episodes)"
        )
    run, ep = report.runs[system], report.episodes[episode]
    result, execution = run.results[episode], run.executions[episode]
    slots = np.arange(result.slots)
    fig, axes = plt.subplots(4, 1, figsize=(8, 9), height_ratios=(1, 1, 2, 3))
    axes[0].step(slots, result.mode, where="post", label="operator side")
    axes[0].step(
        np.arange(result.robot_mode.size),
        result.robot_mode,
        where="post",
        linestyle="--",
        label="robot",
    )
    axes[0].set_yticks([TELE, AUTO], ["tele", "auto"])
    axes[0].legend(fontsize=8, loc="upper right")
    sent, lost = result.sent, result.sent & ~result.delivered
    axes[1].vlines(slots[sent & ~lost], 0, 1, color="tab:green", linewidth=0.5, label="delivered")
    axes[1].vlines(slots[lost], 0, 1, color="tab:red", linewidth=1.0, label="lost")
    axes[1].set_yticks([])
    axes[1].legend(fontsize=8, loc="upper right")
    axes[1].set_ylabel("packets")
    for k, name in enumerate(report.classes):
        axes[2].plot(slots, result.beliefs[:, k], label=f"L({name})")
    for e in result.events:
        axes[2].axvline(e.slot, color="grey", linestyle=":", linewidth=0.8)
    axes[2].set_ylabel("belief")
    axes[2].set_xlabel("slot")
    axes[2].legend(fontsize=8, ncol=len(report.classes), loc="upper left")
    pen = ep.pen_down if ep.pen_down is not None else np.ones(ep.length, dtype=bool)
    axes[3].plot(*ep.ee[:2, pen], ".", markersize=2, color="black", label="true path")
    contact = (
        execution.pen_contact
        if execution.pen_contact is not None
        else np.ones(execution.ee.shape[1], dtype=bool)
    )
    axes[3].plot(
        *execution.ee[:2, contact],
        ".",
        markersize=2,
        color="tab:orange",
        label="executed (in contact)",
    )
    axes[3].set_aspect("equal")
    axes[3].legend(fontsize=8)
    verdict = "success" if run.success[episode] else "failure"
    axes[0].set_title(
        f"{system}: episode {int(report.indices[episode])} ('{ep.label}'), "
        f"{result.packets_sent}/{result.slots} packets, {verdict}"
    )
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
