"""What one lock-step step produced, as the orchestrator hands it to a recorder.

A neutral record type: the runtime fills it from the wire messages of step
``k``; recorders (Rerun) and summaries read it. Arrays are float64, shape
``(n,)`` in the plant's joint order, SI units (docs/conventions.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class StepRecord:
    """Everything known about step ``k`` once its exchange completed.

    Attributes
    ----------
    k : int
        Step index from the start of the run.
    t : float
        Simulated time of sample ``k``, s.
    q, qd : ndarray
        Measured joint positions (rad) and velocities (rad/s) at ``t_k``.
    q_ref, qd_ref, qdd_ref : ndarray
        Reference position, velocity, acceleration at ``t_k``.
    tau_cmd : ndarray
        Controller torque before clipping, N m.
    tau : ndarray
        Torque sent to the plant for ``[t_k, t_k + dt]`` (after the
        controller's clipping), N m.
    tau_applied : ndarray
        Torque the plant reports it applied over the step ending at ``t_k``, N m.
    saturated : ndarray of bool
        ``tau != tau_cmd`` per joint.
    xhat1, xhat2, xhat3, psi_hat, s_hat : ndarray
        Observer estimates and estimated sliding surface used at step ``k``
        (rad, rad/s, -, rad/s^2, rad/s).
    lambda_d, lambda_hat : ndarray
        Gain in force at step ``k`` and the ES estimate (1/s). In shared-gain
        mode every joint carries the same value.
    cost, cost_hp : ndarray
        ES cost ``J(k)`` and its high-passed value ``eta(k)``.
    exchange_latency_s : float
        Wall time from publishing sample ``k`` to receiving ``tau_k``, s.
    step_wall_s : float
        Wall time of the whole step ``k`` (grant to next sample), s.
    """

    k: int
    t: float
    q: np.ndarray
    qd: np.ndarray
    q_ref: np.ndarray
    qd_ref: np.ndarray
    qdd_ref: np.ndarray
    tau_cmd: np.ndarray
    tau: np.ndarray
    tau_applied: np.ndarray
    saturated: np.ndarray
    xhat1: np.ndarray
    xhat2: np.ndarray
    xhat3: np.ndarray
    psi_hat: np.ndarray
    s_hat: np.ndarray
    lambda_d: np.ndarray
    lambda_hat: np.ndarray
    cost: np.ndarray
    cost_hp: np.ndarray
    exchange_latency_s: float = float("nan")
    step_wall_s: float = float("nan")
