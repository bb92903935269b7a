"""The simulated teleoperation testbed: operator models and a Franka Panda writing with a pen."""
