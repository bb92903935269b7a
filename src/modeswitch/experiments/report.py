"""The self-contained HTML report: every figure embedded, our numbers beside the paper's."""

from __future__ import annotations

import base64
import html
import os
import platform
from pathlib import Path
from typing import Any

from modeswitch import paper
from modeswitch.atomic import atomic_open, json_text

PAPER_ACCURACY_NOTE = "more than 90 % accuracy after 60 % of the task"
PAPER_HEADLINE = "up to 50 % communication load reduction with improved task completion"

_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;max-width:1000px;
margin:2em auto;padding:0 1em;color:#222;line-height:1.45}
h1{font-size:1.7em}h2{border-bottom:1px solid #ddd;padding-bottom:.2em;margin-top:1.8em}
table{border-collapse:collapse;margin:.8em 0;font-size:.92em}
td,th{border:1px solid #ccc;padding:.25em .6em;text-align:right}th{background:#f3f3f3}
td:first-child,th:first-child{text-align:left}
figure{margin:1em 0}figure img{max-width:100%;border:1px solid #eee}
figcaption{font-size:.9em;color:#555}.ok{color:#17702a;font-weight:600}.no{color:#a33;font-weight:600}
.note{background:#f8f8f0;border-left:4px solid #cc9;padding:.5em 1em}
pre{background:#f6f6f6;padding:.8em;overflow-x:auto;font-size:.8em}
"""


def _img(path: Path, caption: str) -> str:
    if not path.is_file():
        return f"<p class='no'>missing figure: {html.escape(str(path.name))}</p>"
    data = base64.b64encode(path.read_bytes()).decode()
    return (
        f"<figure><img alt='{html.escape(caption)}' src='data:image/png;base64,{data}'>"
        f"<figcaption>{html.escape(caption)}</figcaption></figure>"
    )


def _table(header: list[str], rows: list[list[Any]]) -> str:
    head = "".join(f"<th>{html.escape(str(h))}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{_cell(c)}</td>" for c in row) + "</tr>" for row in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _cell(value: Any) -> str:
    if value is None:  # a NaN, stored as JSON null
        return "n/a"
    if isinstance(value, float):
        return f"{value:.3f}" if abs(value) < 100 else f"{value:.1f}"
    return html.escape(str(value))


def _verdict(ok: bool, text: str) -> str:
    return f"<span class='{'ok' if ok else 'no'}'>{'✔' if ok else '✘'} {html.escape(text)}</span>"


def _intent_section(results: dict[str, Any], figures: dict[str, Path]) -> str:
    intent = results.get("intent")
    if not intent:
        return ""
    pct = intent["observation_pct"]
    acc = [100 * a for a in intent["accuracy_mean"]]
    std = [100 * s for s in intent["accuracy_std"]]
    from_60 = [a for p, a in zip(pct, acc, strict=True) if p >= 60]
    ok = bool(from_60) and min(from_60) > 90
    rows = [[f"{p:g} %", a, s] for p, a, s in zip(pct, acc, std, strict=True)]
    return (
        "<h2>Task-level prediction: intention recognition (paper fig. 3)</h2>"
        + _img(figures["fig3"], "Accuracy against observation length, mean and std over folds")
        + _table(["observation", "accuracy % (mean)", "std"], rows)
        + f"<p>Paper: {PAPER_ACCURACY_NOTE}. Ours: "
        + _verdict(ok, f"minimum from 60 % on = {min(from_60):.1f} %" if from_60 else "n/a")
        + "</p>"
    )


def _trajectory_section(results: dict[str, Any], figures: dict[str, Path]) -> str:
    traj = results.get("trajectory")
    if not traj:
        return ""
    rows = []
    for i, pct in enumerate(traj["observation_pct"]):
        for split in ("train", "test"):
            row = [f"{pct:g} %", split]
            for name in ("lstm", "cnn"):
                ours = traj[name][f"{split}_rrmse_pct"][i]
                row += [ours, paper.RRMSE_PCT[name][split][i]]
            rows.append(row)
    out = (
        "<h2>Trajectory-level prediction (paper table II)</h2>"
        + _table(
            ["observation", "RRMSE", "LSTM (ours)", "LSTM (paper)", "CNN (ours)", "CNN (paper)"],
            rows,
        )
        + "<p>RRMSE in % (definition in docs/metrics.md: per channel RMSE over the "
        "predicted horizon divided by the channel's range over the episode, averaged over "
        "the joint-angle channels). Mean over folds.</p>"
    )
    if "fig_trajectory" in figures:
        out += _img(figures["fig_trajectory"], "Observed, predicted, executed and true paths")
    if traj.get("eps_t_executed"):
        ex = traj["eps_t_executed"]
        out += _table(
            ["observation", "eps_t (rrmse)", "eps_t (executed)"],
            [
                [f"{p:g} %", r, e]
                for p, r, e in zip(
                    ex["observation_pct"],
                    traj["eps_t_rrmse"]["error_mean"],
                    ex["error_mean"],
                    strict=False,
                )
            ],
        )
    return out


def _policy_table(policies: dict[str, Any]) -> str:
    """One row per policy of an agent stage's results."""
    columns = ("comm_load_reduction", "task_completion_probability", "success_rate")
    rows = [
        [name, *(r[c] for c in columns), r["switches"], r["fallbacks"]]
        for name, r in policies.items()
    ]
    header = ["policy", "load reduction (1 - d/Z)", "P_o", "sampled success"]
    return _table([*header, "switches / episode", "fallbacks / episode"], rows)


def _agent_section(results: dict[str, Any], figures: dict[str, Path]) -> str:
    agent = results.get("agent")
    if not agent:
        return ""
    psi = agent["psi"]
    dqn = agent["policies"]["dqn"]
    ok_load = dqn["comm_load_reduction"] >= 0.5
    ok_po = dqn["task_completion_probability"] >= psi
    return (
        "<h2>The mode-switching agent (paper figs. 4 and 5, and the headline)</h2>"
        + _img(figures["fig4"], "DQN training: task completion probability against steps")
        + _img(figures["fig5"], "One held-out task: mode over time, switches and fallbacks")
        + _policy_table(agent["policies"])
        + f"<p>Paper: {PAPER_HEADLINE}. Ours (held-out episodes, ψ = {psi}): "
        + _verdict(
            ok_load and ok_po,
            f"DQN removes {100 * dqn['comm_load_reduction']:.1f} % of the load at "
            f"P_o = {dqn['task_completion_probability']:.3f}",
        )
        + f"; {100 * agent['dqn_vs_oracle_reduction']:.0f} % of the oracle's reduction.</p>"
        + _cross_fit_table(agent.get("cross_fit"))
        + _other_mapping(results.get("agent_other_mapping"), agent)
    )


def _cross_fit_table(cross: dict[str, Any] | None) -> str:
    """Every seed on every episode, each fold scored by the agent that held it out."""
    if not cross:
        return ""
    rows = [
        [
            seed,
            f"{row['comm_load_reduction']:.3f} ± {row['comm_load_reduction_se']:.3f}",
            f"{100 * row['vs_oracle_reduction']:.1f} %",
            f"{row['task_success']:.3f} ± {row['task_success_se']:.3f}",
            "yes" if row["task_success"] >= cross["psi"] else "no",
        ]
        for seed, row in cross["seeds"].items()
    ]
    oracle = cross["oracle"]
    return (
        f"<p>Cross-fitted: each seed trained once per held-out fold (folds {cross['folds']}) "
        f"and scored on all {cross['episodes']} episodes; the oracle reaches "
        f"{oracle['comm_load_reduction']:.3f} at task success {oracle['task_success']:.3f}.</p>"
        + _table(
            [
                "seed",
                "load reduction ± s.e.",
                "of the oracle's",
                "task success ± s.e.",
                "task success ≥ ψ",
            ],
            rows,
        )
    )


def _other_mapping(other: dict[str, Any] | None, agent: dict[str, Any]) -> str:
    """The same agent stage under the other eps_t mapping (executed: closed-loop completions)."""
    if not other:
        return ""
    mapping = other.get("eps_t_mapping", "other")
    dqn = other["policies"]["dqn"]
    return (
        f"<h3>The same stage with the {html.escape(str(mapping))} eps_t</h3>"
        + _policy_table(other["policies"])
        + "<p>"
        + _verdict(
            dqn["task_completion_probability"] >= other["psi"],
            f"DQN: {100 * dqn['comm_load_reduction']:.1f} % less load at "
            f"P_o = {dqn['task_completion_probability']:.3f}",
        )
        + ". With the closed-loop eps_t an early autonomous completion usually fails, so "
        "waiting pays; the paper's reward pays its bonus per episode whenever that "
        "episode's P_o exceeds ψ, under which switching at once earns about as much as "
        "the threshold rule that meets ψ on average (docs/switching.md).</p>"
        + _cross_fit_table(other.get("cross_fit"))
    )


def _analytic_section(figures: dict[str, Path]) -> str:
    captions = {
        "fig6": "Task completion probability and communication load against P_t "
        "(ρ = 0.85, b = 256 bits/slot, ε_d = ε_q = 1e-5)",
        "fig7": "Task completion probability against P_t for several ρ",
        "fig8": "Task completion probability against packet loss probability (P_t = 0.7, ρ = 0.85)",
        "fig9": "Task completion probability against ρ (P_t = 0.7, ε = 1e-5)",
    }
    body = "".join(_img(figures[k], c) for k, c in captions.items() if k in figures)
    return "<h2>Overall results (paper figs. 6-9, analytic model)</h2>" + body


def _completion_section(results: dict[str, Any], figures: dict[str, Path]) -> str:
    """Does autonomy finish the task: failure against observation, both criteria, with the
    second-human floor and the task criterion's calibration."""
    completion = (results.get("trajectory") or {}).get("completion")
    if not completion:
        return ""
    body = (
        "<h2>Does autonomy finish the task? Closed-loop completions (measured)</h2>"
        f"<p>{completion['episodes']} held-out letters, each finished by the robot from "
        "each observation length with the right intention given and the remaining duration "
        "estimated. <b>task</b>: the finished letter is a legible instance of the intended "
        "one (named by a classifier of complete letters, within the human range of shape "
        "and place, continuous at the hand-over); <b>strict</b>: the robot reproduced the "
        "operator's own remainder (Hausdorff within 10 % of the letter's size). The second "
        "human (same past, same writer, fresh randomness in the future) is the floor of "
        "strict. Default method (used by the agent and the sessions): "
        f"<b>{html.escape(completion['default_method'])}</b>.</p>"
    )
    if "fig_completion" in figures:
        body += _img(figures["fig_completion"], "Failure rate against observation length")
    pct = completion["task"][completion["default_method"]]["observation_pct"]
    rows = []
    for criterion in ("task", "strict", "task_recognised_intention", "strict_recognised_intention"):
        for name, table in (completion.get(criterion) or {}).items():
            rows.append([criterion.replace("_", " "), name, *table["failure_rate"]])
    body += _table(["criterion", "method", *[f"{p} %" for p in pct]], rows)
    cal = completion["calibration"]
    body += (
        "<p>Calibration of <b>task</b> on held-out letters (fitted on the training "
        "letters only):</p>"
        + _table(
            ["held-out letters", "count", "share", "goal"],
            [
                ["genuine, accepted", cal["genuine_letters"], cal["genuine_accepted"], ">= 0.97"],
                [
                    "with an operator slip, rejected",
                    cal["slipped_letters"],
                    cal["slip_rejected"],
                    ">= 0.97",
                ],
                [
                    "finished as another class, rejected",
                    cal["swapped_letters"],
                    cal["swapped_rejected"],
                    ">= 0.99",
                ],
            ],
        )
    )
    return body


def _sessions_section(results: dict[str, Any], figures: dict[str, Path]) -> str:
    sessions = results.get("sessions")
    if not sessions:
        return ""
    body = "<h2>Closed-loop sessions: measured, not computed</h2>"
    for key, caption in (
        ("fig8_measured", "Measured task success against packet loss"),
        ("fig9_measured", "Measured task success against ρ"),
        ("timeline", "One session: mode, packets, losses, pen path"),
    ):
        if key in figures:
            body += _img(figures[key], caption)
    return (
        body
        + _sessions_table(sessions)
        + f"<pre>{html.escape(json_text(sessions.get('summary', {})))}</pre>"
    )


def _headline(results: dict[str, Any]) -> str:
    """The first table: what a user sees in a session, the analytic model beside it."""
    sessions = results.get("sessions")
    summary = (sessions or {}).get("summary", {})
    systems = summary.get("systems", {})
    if not {"conventional", "proposed"} <= set(systems):
        return (
            "<h2>Headline</h2><p>No closed-loop sessions ran (the data set has no joint "
            "angles and pen path), so there is no measured headline.</p>"
        )
    conv, prop = systems["conventional"], systems["proposed"]
    agent = results.get("agent") or {}
    analytic = (agent.get("policies") or {}).get("dqn", {})
    text = (
        f"<h2>Headline: measured in closed-loop sessions</h2><p>{summary.get('episodes')} "
        f"held-out episodes on the simulated Panda, packet loss "
        f"{summary.get('network', {}).get('mean_loss_rate', float('nan')):.2g}, "
        f"rho {summary.get('rho')}, success judged by the "
        f"<b>{html.escape(str(summary.get('criterion')))}</b> criterion. The proposed system "
        f"sent {summary.get('load_reduction', 0.0):.0%} fewer packets than conventional "
        f"teleoperation; its measured success is {prop['success_rate']:.3f} against "
        f"{conv['success_rate']:.3f}. <em>Analytic</em> columns are the completion model's "
        f"P_o, not measurements.</p>"
    )
    cell = summary.get("cell") or {}
    served = cell.get("successful_operators")
    if served:
        text += (
            f"<p>One {cell['total_bandwidth_hz'] / 1e6:.0f} MHz cell sustains "
            f"{cell['conventional']['max_operators']} conventional and "
            f"{cell['switching']['max_operators']} switching operators at the overload "
            f"target; counting only operators whose tasks succeed (measured success rate "
            f"times operators): {served['conventional']:.1f} against "
            f"{served['switching']:.1f}.</p>"
        )
    return (
        text
        + _sessions_table(sessions)
        + (
            f"<p>Analytic, on the agent stage's held-out belief table (no robot): DQN load "
            f"reduction {analytic.get('comm_load_reduction', float('nan')):.3f}, P_o "
            f"{analytic.get('task_completion_probability', float('nan')):.3f}, expected task "
            f"success {analytic.get('task_success', float('nan')):.3f}.</p>"
        )
    )


def _sessions_table(sessions: dict[str, Any]) -> str:
    """Measured load and success beside the analytic P_o, one row per system."""
    systems = dict(sessions.get("summary", {}).get("systems", {}))
    systems.update(
        {f"proposed ({name})": row for name, row in (sessions.get("variants") or {}).items()}
    )
    if not systems:
        return ""
    rows = []
    for name, r in systems.items():
        low, high = r.get("success_ci95", [float("nan")] * 2)
        analytic = r.get("analytic_p_o")
        rows.append(
            f"<tr><td>{html.escape(name)}</td><td>{r['comm_load']:.3f}</td>"
            f"<td>{r['success_rate']:.3f} [{low:.2f}, {high:.2f}]</td>"
            f"<td>{'-' if analytic is None else f'{analytic:.3f}'}</td>"
            f"<td>{r['switches_per_episode']:.1f}</td>"
            f"<td>{r['fallbacks_per_episode']:.1f}</td></tr>"
        )
    criterion = sessions.get("summary", {}).get("criterion", "strict")
    return (
        f"<p>Success criterion: <b>{html.escape(str(criterion))}</b>. "
        "Packets sent per slot, measured task success (95 % Wilson interval) and the "
        "analytic P_o from each session's own teleoperated fraction and judged switch "
        "(with the recogniser's calibrated confidence there). <em>proposed</em> is the DQN "
        "of the agent stage; <em>proposed (threshold)</em> is the threshold rule tuned on "
        "the same training episodes.</p><table><tr><th>system</th><th>packets / slot</th>"
        "<th>measured success</th><th>analytic P_o</th><th>switches / episode</th>"
        "<th>fallbacks / episode</th></tr>" + "".join(rows) + "</table>"
    )


def _environment(results: dict[str, Any]) -> str:
    software = results.get("software", {})
    machine = {
        "platform": platform.platform(),
        "processor": platform.machine(),
        "cpu_count": os.cpu_count(),
    }
    rows = [[k, v] for k, v in {**software, **machine}.items()]
    timings = [[k, round(v, 1)] for k, v in results.get("timings_s", {}).items()]
    return (
        "<h2>Configuration, software, machine</h2>"
        + _table(["item", "value"], rows)
        + _table(["stage", "seconds"], timings)
        + f"<pre>{html.escape(json_text(results.get('config', {})))}</pre>"
    )


def write_report(
    results: dict[str, Any], figures: dict[str, Path], target: Path, differences: list[str]
) -> Path:
    """Write ``report.html`` with every figure embedded as a data URI."""
    dataset = results.get("dataset", {})
    parts = [
        "<!doctype html><html lang='en'><head><meta charset='utf-8'>",
        "<title>modeswitch: reproduction report</title>",
        f"<style>{_CSS}</style></head><body>",
        "<h1>Intelligent mode-switching for teleoperation: reproduction report</h1>",
        f"<p>Profile <b>{html.escape(str(results.get('profile')))}</b>; data set: "
        f"{dataset.get('episodes', '?')} episodes, classes "
        f"{html.escape(', '.join(dataset.get('classes', {})))}, "
        f"{len(dataset.get('channels', []))} channels, mean "
        f"{dataset.get('length', {}).get('mean', float('nan')):.0f} slots.</p>",
        _headline(results),
        "<h2>Where and why our results differ from the paper</h2><div class='note'><ul>",
        *[f"<li>{html.escape(d)}</li>" for d in differences],
        "</ul></div>",
        "<h2>The data set</h2>",
    ]
    for key, caption in (
        ("letters", "Letters as the simulated pen drew them"),
        ("channels", "One episode's channels k_t over time"),
    ):
        if key in figures:
            parts.append(_img(figures[key], caption))
    parts += [
        _intent_section(results, figures),
        _trajectory_section(results, figures),
        _completion_section(results, figures),
        _agent_section(results, figures),
        _analytic_section(figures),
        _sessions_section(results, figures),
        _environment(results),
        "</body></html>",
    ]
    with atomic_open(target, "w") as handle:
        handle.write("\n".join(parts))
    return target
