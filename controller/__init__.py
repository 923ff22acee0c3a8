"""SMCSPO + extremum-seeking controller: the pure numerical core.

The observer (eqs. 9-12), the sliding law (17-21), extremum seeking and its
costs (46-47), the reference trajectories and the baselines (PD, computed
torque), over numpy with explicit state; :mod:`controller.native` runs the
same arithmetic from the shared C core through ctypes.

May import: numpy, the standard library and :mod:`common`. Never Zenoh,
PyBullet, fmpy or Rerun, and nothing of :mod:`plant`, :mod:`fmu` or
:mod:`orchestrator` (``tests/test_layers.py`` checks this).
"""

from smcspo.controller.adaptive import AdaptiveController, ControllerConfig, ControllerState  # noqa: E402
from smcspo.controller.trajectory import ConstantTrajectory, CubicTrajectory  # noqa: E402

__all__ = ["AdaptiveController", "ControllerConfig", "ControllerState", "ConstantTrajectory", "CubicTrajectory"]
