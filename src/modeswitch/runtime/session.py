"""Simulated teleoperation sessions: conventional teleoperation against the proposed framework.

Both systems meet the same operators (one ``OperatorSkill`` draw per episode) and the same
network (a ``PacketChannel`` seeded per episode, which draws loss and jitter every slot whether
or not a packet is sent, so slot t has the same fate in both systems). The control loop
(``pipeline.run_control_loop``) produces each session's joint targets; the robot's execution of
them (PyBullet or an injected executor) happens after the loop, since the targets do not depend
on robot feedback. A task succeeds when the executed pen path passes ``check_completion``
against the recorded path and no operator error reached the robot. See docs/runtime.md.

The parts: ``session_setup`` (the models, ``SessionSetup``, the report), ``session_run``
(running and judging, ``run_sessions``), ``session_summary`` (measured load and success, the
analytic P_o, the cell analysis), ``session_sweeps`` (sweeps over loss and rho, the plots) and
``session_executor`` (the PyBullet Panda). This module gathers them under one name.
"""

from modeswitch.runtime.session_executor import PandaSessionExecutor
from modeswitch.runtime.session_run import run_sessions
from modeswitch.runtime.session_setup import (
    BITS_PER_SLOT,
    SYSTEMS,
    PathClassifier,
    SessionError,
    SessionExecutor,
    SessionModels,
    SessionReport,
    SessionSetup,
    SystemRun,
    channel_config,
    episode_seed,
)
from modeswitch.runtime.session_summary import detection_delays, summarise
from modeswitch.runtime.session_sweeps import (
    plot_sweep,
    plot_timeline,
    success_vs_loss,
    success_vs_rho,
)

__all__ = [
    "BITS_PER_SLOT",
    "SYSTEMS",
    "PandaSessionExecutor",
    "PathClassifier",
    "SessionError",
    "SessionExecutor",
    "SessionModels",
    "SessionReport",
    "SessionSetup",
    "SystemRun",
    "channel_config",
    "detection_delays",
    "episode_seed",
    "plot_sweep",
    "plot_timeline",
    "run_sessions",
    "success_vs_loss",
    "success_vs_rho",
    "summarise",
]
