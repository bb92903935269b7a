"""modeswitch: intelligent mode-switching between teleoperation and autonomous mode.

The packages follow the data flow, and imports flow the same way, never back:
testbed -> data -> intent -> trajectory -> comms/completion -> switching -> runtime -> experiments.
"""

__version__ = "0.1.0"
