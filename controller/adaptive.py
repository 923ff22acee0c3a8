"""The adaptive controller: SMCSPO (9)-(23) + extremum seeking (24)-(26) + cost (46)-(47).

``AdaptiveController(config).step(k, t, q, qd, q_ref, qd_ref, qdd_ref)`` runs one
step of docs/conventions.md ("One step, in order") and returns a
:class:`ControlOutput`. numpy, or the controller FMU's C core through ctypes
(``kernel = "native"``, :mod:`controller.native`); the state is explicit
(:meth:`AdaptiveController.get_state` / :meth:`~AdaptiveController.set_state`). Its
configuration, :class:`ControllerConfig`, is in :mod:`controller.config` (re-exported here).
"""

from __future__ import annotations

import ctypes
import math
import warnings
from dataclasses import dataclass

import numpy as np

from smcspo.controller.costs import WindowedCost, unit_scale
from smcspo.common.errors import ParameterError, SmcspoError
from smcspo.controller.es import EsState, ExtremumSeeker
from smcspo.controller.kernel import JPREV, OUTPUT_ROWS, ZETA, FusedStep
from smcspo.controller.smcspo import Smcspo, SmcspoState, startup_transfer

from smcspo.controller.config import (  # noqa: F401 (re-exported: the controller's configuration)
    KERNELS, PER_JOINT_FIELDS, ControllerConfig, _finite_scalar, _per_joint)


@dataclass(slots=True)
class ControlOutput:
    """What step ``k`` produced; arrays of shape (n,), fresh each step.

    Attributes
    ----------
    tau : torque sent to the plant for ``[t_k, t_k+1]`` (clipped), N m.
    tau_cmd : torque before clipping, N m.
    saturated : bool, ``tau != tau_cmd``.
    lambda_d : gain in force at step ``k``, 1/s.
    lambda_hat : ES estimate ``lambda_hat(k)``, 1/s.
    cost : ES cost ``J(k)`` (in shared mode the shared cost, on every joint).
    cost_hp : high-passed cost ``eta(k)``.
    xhat1, xhat2, xhat3 : observer states used at step ``k`` (before the update), rad, rad/s, -.
    psi_hat : perturbation estimate (12), rad/s^2.
    s_hat : estimated sliding surface (17), rad/s.
    """

    tau: np.ndarray
    tau_cmd: np.ndarray
    saturated: np.ndarray
    lambda_d: np.ndarray
    lambda_hat: np.ndarray
    cost: np.ndarray
    cost_hp: np.ndarray
    xhat1: np.ndarray
    xhat2: np.ndarray
    xhat3: np.ndarray
    psi_hat: np.ndarray
    s_hat: np.ndarray


@dataclass
class ControllerState:
    """Everything :meth:`AdaptiveController.step` reads and writes besides the config."""

    smcspo: SmcspoState
    es: EsState
    cost_ring: np.ndarray
    cost_pos: int

    def copy(self) -> "ControllerState":
        return ControllerState(self.smcspo.copy(), self.es.copy(), self.cost_ring.copy(), self.cost_pos)

    def __eq__(self, other) -> bool:
        return (isinstance(other, ControllerState) and self.smcspo == other.smcspo
                and self.es == other.es and self.cost_pos == other.cost_pos
                and np.array_equal(self.cost_ring, other.cost_ring))


_INPUT_NAMES = ("q", "qd", "q_ref", "qd_ref", "qdd_ref")
_concatenate = np.concatenate
_not_equal = np.not_equal


def _native_kernel(config: ControllerConfig):
    """A :class:`controller.native.NativeStep` for ``config``, or None when ``kernel = "auto"``
    and it cannot be built here (warned); ``kernel = "native"`` raises instead."""
    from smcspo.controller.native import NativeStep

    try:
        return NativeStep(config)
    except SmcspoError as exc:
        if config.kernel == "native":
            raise SmcspoError(f"kernel='native' was requested but the C kernel is not available: {exc}") from exc
        warnings.warn(f"controller kernel 'auto': the native C kernel is not available, using kernel='modular' "
                      f"(bit-identical, ~5x slower per step). Reason: {exc}", RuntimeWarning, stacklevel=3)
        return None


class AdaptiveController:
    """SMCSPO with its gain ``lambda_d`` tuned online by extremum seeking.

    Parameters
    ----------
    config : ControllerConfig

    Call :meth:`step` once per sample ``k = 0, 1, ...`` (``t = k dt``); the
    first step after construction or :meth:`reset` initialises the observer
    from the measured position (conventions item 2).

    ``config.kernel`` picks the implementation of the step; all run the same
    algebra and have the same state (:attr:`kernel_name` is the one in use):

    - ``"native"`` (what ``"auto"``, the default, picks when gcc is available):
      :class:`controller.native.NativeStep`, the C core of the controller FMU
      (``fmu/smcspo_controller/sources/smcspo_core.c``) through ctypes, one foreign
      call per step; bit-identical to ``"modular"`` (also for ``window_samples > 1``)
      and to the FMU, ~6x faster (docs/controller.md, Speed).
      If ``"auto"`` cannot build it, the controller warns and uses ``"modular"``;
      an explicit ``"native"`` raises :class:`~common.errors.SmcspoError` instead;
    - ``"modular"``: :class:`controller.smcspo.Smcspo` +
      :class:`controller.es.ExtremumSeeker` + :class:`controller.costs.WindowedCost`,
      elementwise ufuncs in a fixed order (the C controller FMU mirrors this order
      operation for operation, so the two agree bit for bit);
    - ``"fused"``: :class:`controller.kernel.FusedStep`, the same algebra as a few
      dense matrix products (~40 numpy calls instead of ~70; measured 1.0-1.3x faster,
      depending on machine load), agrees with ``"modular"`` to rounding
      (~1e-14 relative), not bit for bit.
    """

    def __init__(self, config: ControllerConfig) -> None:
        if not isinstance(config, ControllerConfig):
            raise ParameterError(f"config must be a ControllerConfig, got {type(config).__name__}")
        self.config = c = config
        self.n = n = c.n_joints
        self.es = c.seeker()
        self.cost = WindowedCost(c.cost, n, c.window_samples)
        native = _native_kernel(c) if c.kernel in ("auto", "native") else None
        self.kernel_name = "native" if native is not None else ("modular" if c.kernel == "auto" else c.kernel)
        self._fused = self.kernel_name == "fused"
        self._native = native is not None
        self._py_es = False
        if self._native:
            self.kernel = native
            self.core = None
            self._u = native.inputs
            self._out = native.out
            self._call = native.call
            self._buffers = native.buffers
            self.step = self._step_native
        elif self._fused:
            self.kernel = FusedStep(J=c.J, B=c.B, eps_o=c.eps_o, eps_c=c.eps_c, tau_max=c.tau_max,
                                    dt=c.dt, weights=c.weights, scale=unit_scale(c.cost_unit), h=c.h)
            self.core = None
            self.step = self._step_fused
        else:
            self.kernel = None
            self.core = Smcspo(c.J, c.B, c.eps_o, c.eps_c, c.tau_max, c.dt, self.es.lambda_d)
            scale = unit_scale(c.cost_unit)
            self._w1, self._w2, self._w3 = (np.full(n, w * scale) for w in c.weights)
            self._g = np.zeros(n)
            self._tmp = np.zeros(n)
        self._shared = c.es_mode == "shared"
        self._shared_sum = self._shared and c.shared_cost == "sum"
        self._shared_idx = c.shared_cost if (self._shared and not self._shared_sum) else None
        self._J_shared_in = np.zeros(n)
        self._ones_n = np.ones(n)
        self._es_on = c.es_enabled
        self._start_on = c.lambda_start > 0.0
        self._start = (c.dt, c.lambda_start, c.t_start)
        self.initialised = False
        self.reset()

    # -- state -----------------------------------------------------------------
    def reset(self) -> None:
        """Back to the state before the first step (observer uninitialised, ``lambda_hat = lambda_d_ini``).

        Also (re)binds the seeker ``self.es``: a subclass may replace it, then call ``reset()``.
        """
        # where the cost J(k) is written: the ES row the filter reads
        self._J_row = self.kernel.J if self._fused else self.es.J
        self._Jj = self._J_shared_in if self._shared else self._J_row
        self.es.reset()
        if self._start_on:  # the start-up schedule's gain at t = 0
            np.maximum(self.es.lambda_d, self.config.lambda_start, out=self.es.lambda_d)
        self.cost.reset()
        if self._native:
            kn = self.kernel
            # (25)-(26) in C unless the seeker is a subclass with its own law or other settings
            es, c = self.es, self.config
            kn.set_es_in_c(type(es).adapt_rows is ExtremumSeeker.adapt_rows
                           and type(es).dither is ExtremumSeeker.dither
                           and (es.gamma, es.alpha, es.omega) == (c.gamma, c.alpha, c.omega_rad_per_sample)
                           and (es.fade_start, es.fade_end, es.dt) == (c.fade_start, c.fade_end, c.dt)
                           and type(es).adapt_cycle is ExtremumSeeker.adapt_cycle
                           and (es.update_mode, es.cycle_samples, es.cycle_offset, es.cycle_target,
                                es.cycle_settle, es.cycle_rearm)
                           == (c.es_update, c.cycle_samples, c.cycle_offset, c.cycle_target, c.cycle_settle,
                               c.cycle_rearm)
                           and np.array_equal(es.lambda_min, c.lambda_min)
                           and np.array_equal(es.lambda_max, c.lambda_max))
            self._py_es = self._es_on and not kn.es_in_c
            kn.set_startup_in_c(not self._py_es)
            kn.reset(self.es.lambda_hat, self.es.lambda_d)
        elif self._fused:
            kn = self.kernel
            kn.W[...] = 0.0
            kn.lambda_hat[...] = self.es.lambda_hat
            kn.set_lambda(self.es.lambda_d)
        else:
            self.core.reset()
            self.core.set_lambda(self.es.lambda_d)
        self.initialised = False

    def get_state(self) -> ControllerState:
        """A deep copy of the controller state."""
        if self._native:
            kn = self.kernel
            ring, pos = kn.cost_ring_state()
            return ControllerState(SmcspoState(kn.xhat.copy(), self.initialised),
                                   EsState(kn.zeta.copy(), kn.cost_prev.copy(), kn.lambda_hat.copy(),
                                           kn.lambda_d.copy(), kn.cycle.copy()),
                                   ring, pos)
        ring, pos = self.cost.get_state()
        if self._fused:
            kn = self.kernel
            return ControllerState(SmcspoState(kn.xhat.copy(), self.initialised),
                                   EsState(kn.W[ZETA].copy(), kn.W[JPREV].copy(), kn.lambda_hat.copy(),
                                           kn.lambda_d.copy(), self.es.cycle.copy()),
                                   ring, pos)
        return ControllerState(self.core.get_state(), self.es.get_state(), ring, pos)

    def set_state(self, state: ControllerState) -> None:
        """Restore a state from :meth:`get_state`; later steps repeat bit for bit."""
        if not isinstance(state, ControllerState):
            raise ParameterError(f"state must be a ControllerState, got {type(state).__name__}")
        if np.shape(state.smcspo.xhat) != (3, self.n):
            raise ParameterError(f"state.smcspo.xhat must have shape (3, {self.n}), "
                                 f"got {np.shape(state.smcspo.xhat)}")
        for name in ("zeta", "J_prev", "lambda_hat", "lambda_d"):
            if np.shape(getattr(state.es, name)) != (self.n,):
                raise ParameterError(f"state.es.{name} must have shape ({self.n},)")
        self.initialised = bool(state.smcspo.initialised)
        self.cost.set_state((state.cost_ring, state.cost_pos))
        if self._native:
            kn = self.kernel
            kn.xhat[...] = state.smcspo.xhat
            kn.state.initialised = int(self.initialised)
            kn.zeta[...] = state.es.zeta
            kn.cost_prev[...] = state.es.J_prev
            kn.lambda_hat[...] = state.es.lambda_hat
            kn.lambda_d[...] = state.es.lambda_d
            kn.cycle[...] = 0.0 if state.es.cycle is None else state.es.cycle
            kn.set_cost_ring_state(state.cost_ring, state.cost_pos)
        elif self._fused:
            kn = self.kernel
            kn.xhat[...] = state.smcspo.xhat
            kn.W[ZETA] = state.es.zeta
            kn.W[JPREV] = state.es.J_prev
            kn.lambda_hat[...] = state.es.lambda_hat
            kn.set_lambda(state.es.lambda_d)
            self.es.cycle[...] = 0.0 if state.es.cycle is None else state.es.cycle
        else:
            self.core.set_state(state.smcspo)
            self.es.set_state(state.es)
            self.core.set_lambda(self.es.lambda_d)

    # -- one step ------------------------------------------------------------------
    def step(self, k: int, t: float, q, qd, q_ref, qd_ref, qdd_ref) -> ControlOutput:
        """One controller step from sample ``k`` (docs/conventions.md items 1-10).

        Parameters
        ----------
        k : int
            Sample index (``t_k = k dt``); the dither phase is ``omega k``.
        t : float
            Time since the run started, s (TISE weight (47)).
        q, qd : ndarray, shape (n,)
            Measured joint positions (rad) and velocities (rad/s) at ``t_k``.
        q_ref, qd_ref, qdd_ref : ndarray, shape (n,)
            Reference position, velocity, acceleration at ``t_k``.

        Returns
        -------
        ControlOutput
            ``tau`` is to be held over ``[t_k, t_k+1]``.

        Raises
        ------
        ParameterError
            An input has the wrong length or contains NaN/inf (the state is unchanged).
        """
        self._check_lengths(q, qd, q_ref, qd_ref, qdd_ref)
        core = self.core
        es = self.es
        init = not self.initialised
        try:
            core.control(q, qd, q_ref, qd_ref, qdd_ref)        # items 2-7
        except ValueError:
            self._abort(init)
            self._raise_shape(q, qd, q_ref, qd_ref, qdd_ref)
        # item 8: g = w1 ehat' + w2 ehat + w3 xtilde2 (46), scaled to cost_unit
        g = self._g
        tmp = self._tmp
        np.multiply(core.ehat_dot, self._w1, out=g)
        np.multiply(core.ehat, self._w2, out=tmp)
        np.add(g, tmp, out=g)
        np.multiply(core.xtilde2, self._w3, out=tmp)
        np.add(g, tmp, out=g)
        # One cheap finiteness check: a NaN/inf in any input reaches tau_cmd or g
        # (0*inf = NaN), and tau_cmd . g is non-finite iff either has a non-finite element.
        if not math.isfinite(core.tau_cmd.dot(g)) or not math.isfinite(t):
            self._raise_nonfinite(init, t, q, qd, q_ref, qd_ref, qdd_ref)
        self._cost_to_es(g, t)                                 # J(k), (46)/(47)/Table II
        es.filter()                                            # (24), eta(k)
        x1, x2, x3, psi, s, tc, tau = core.outputs.copy()
        J, eta, lam, lh = es.outputs.copy()
        out = ControlOutput(tau, tc, tau != tc, lam, lh, J, eta, x1, x2, x3, psi, s)
        core.update()                                          # item 9
        self.initialised = True
        if self._es_on:
            es.adapt(k)                                        # (25)-(26)
        if self._start_on:                                     # item 11: start-up schedule
            dt, l0, ts = self._start
            startup_transfer(core.lambda_d, es.lambda_d if self._es_on else self.config.lambda_d_ini,
                             core.xhat, t, dt, l0, ts, es.lambda_d)
            core.set_lambda(es.lambda_d)
        elif self._es_on:
            core.set_lambda(es.lambda_d)                       # item 1 for step k+1
        return out

    def _step_fused(self, k: int, t: float, q, qd, q_ref, qd_ref, qdd_ref) -> ControlOutput:
        """:meth:`step` with the fused kernel (``config.kernel = "fused"``)."""
        self._check_lengths(q, qd, q_ref, qd_ref, qdd_ref)
        kn = self.kernel
        init = not self.initialised
        try:
            kn.control(q, qd, q_ref, qd_ref, qdd_ref, init)    # items 2-8
        except ValueError:
            self._abort(init)
            self._raise_shape(q, qd, q_ref, qd_ref, qdd_ref)
        # The stages are dense products, so a NaN/inf in any input or state row makes
        # every later row NaN (0*inf = NaN); tau_cmd . g is non-finite iff either is.
        if not math.isfinite(kn.tau_cmd.dot(kn.g)) or not math.isfinite(t):
            self._raise_nonfinite(init, t, q, qd, q_ref, qd_ref, qdd_ref)
        self._cost_to_es(kn.g, t)
        kn.filter()                                            # (24), eta(k)
        tau, tc, lam, lh, J, eta, x1, x2, x3, psi, s = kn.W.take(OUTPUT_ROWS, axis=0)
        out = ControlOutput(tau, tc, tau != tc, lam, lh, J, eta, x1, x2, x3, psi, s)
        kn.commit()                                            # item 9
        self.initialised = True
        if self._start_on:
            lam_old = kn.lambda_d.copy()
            if self._es_on:
                self._adapt_fused(k, kn)                      # (25)-(26)
            dt, l0, ts = self._start                           # item 11: start-up schedule
            startup_transfer(lam_old, kn.lambda_d if self._es_on else self.config.lambda_d_ini,
                             kn.xhat, t, dt, l0, ts, kn.lambda_d)
            kn.set_lambda(kn.lambda_d)
        elif self._es_on:
            self._adapt_fused(k, kn)                          # (25)-(26)
            kn.set_lambda(kn.lambda_d)                         # item 1 for step k+1
        return out

    def _adapt_fused(self, k: int, kn) -> None:
        """(25)-(26), or the cycle law, on the fused kernel's rows."""
        es = self.es
        if es.update_mode == "cycle":
            es.adapt_cycle(k, kn.J, kn.lambda_hat, kn.lambda_d, es.cycle)
        else:
            es.adapt_rows(k, kn.eta, kn.lambda_hat, kn.lambda_d)

    def _step_native(self, k: int, t: float, q, qd, q_ref, qd_ref, qdd_ref) -> ControlOutput:
        """:meth:`step` with the C kernel (``kernel = "native"``): one foreign call.

        The outputs are one copy of the C output block, so the returned arrays
        are fresh (later steps never touch them).
        """
        self._native_step(k, t, q, qd, q_ref, qd_ref, qdd_ref)
        tau, tc, lam, lh, J, eta, x1, x2, x3, psi, s = self._out.copy()
        return ControlOutput(tau, tc, tau != tc, lam, lh, J, eta, x1, x2, x3, psi, s)

    def _native_step(self, k: int, t: float, q, qd, q_ref, qd_ref, qdd_ref) -> None:
        """Items 1-10 in C; the outputs are left in ``self._out`` (``OUT_FIELDS`` rows).

        The inputs are stacked into the C inputs struct by one ``concatenate``; the C
        step checks them (and ``t``) for NaN/inf before touching the state, and the new
        state after; a failed step commits nothing.
        """
        self._check_lengths(q, qd, q_ref, qd_ref, qdd_ref)
        try:
            _concatenate((q, qd, q_ref, qd_ref, qdd_ref), out=self._u)
        except (ValueError, TypeError):
            self._raise_shape(q, qd, q_ref, qd_ref, qdd_ref)
        try:
            rc = self._call(self._buffers, k, t)               # items 1-10 in C, committed if rc == 0
        except ctypes.ArgumentError:
            rc = self._call_coerced(k, t)
        if rc:
            if rc == 1:
                self._raise_nonfinite(False, t, q, qd, q_ref, qd_ref, qdd_ref)
            raise SmcspoError("the controller state became non-finite (diverged); "
                              "check J, B, eps_o, eps_c and lambda_d for this plant")
        self.initialised = True
        if self._py_es:                                        # a seeker subclass's (25)-(26)
            kn = self.kernel
            lam_old = kn.lambda_d.copy() if self._start_on else None
            if self.es.update_mode == "cycle":
                self.es.adapt_cycle(k, self._out[4], kn.lambda_hat, kn.lambda_d, kn.cycle)
            else:
                self.es.adapt_rows(k, self._out[5], kn.lambda_hat, kn.lambda_d)
            if self._start_on:                                 # item 11 (in C with the stock seeker)
                dt, l0, ts = self._start
                startup_transfer(lam_old, kn.lambda_d, kn.xhat, t, dt, l0, ts, kn.lambda_d)

    def step_into(self, k: int, t: float, q, qd, q_ref, qd_ref, qdd_ref, out: np.ndarray) -> None:
        """:meth:`step`, writing its :class:`ControlOutput` into ``out`` instead of new arrays.

        ``out`` : float64 array ``(12, n)``, rows in ``ControlOutput`` field order
        (``tau``, ``tau_cmd``, ``saturated`` as 0.0/1.0, ``lambda_d``, ... ``s_hat``),
        e.g. the first 12 rows of a COMMAND body (``orchestrator.runtime.protocol.CommandFrame``).
        The same values bit for bit as :meth:`step` (tested); with the native kernel no
        Python object is made per step. Raises as :meth:`step` (``out`` untouched then).
        """
        if not self._native:
            o = self.step(k, t, q, qd, q_ref, qd_ref, qdd_ref)
            out[0], out[1], out[2] = o.tau, o.tau_cmd, o.saturated
            out[3:] = (o.lambda_d, o.lambda_hat, o.cost, o.cost_hp, o.xhat1, o.xhat2, o.xhat3, o.psi_hat, o.s_hat)
            return
        self._native_step(k, t, q, qd, q_ref, qd_ref, qdd_ref)
        res = self._out
        out[0:2] = res[0:2]
        _not_equal(res[0], res[1], out=out[2])                 # saturated: tau != tau_cmd
        out[3:] = res[2:]

    def _call_coerced(self, k, t) -> int:
        """The C step with ``k``/``t`` converted (e.g. numpy scalars); named errors otherwise."""
        try:
            ki = int(k)
        except (TypeError, ValueError) as exc:
            raise ParameterError(f"k must be an integer sample index, got {k!r}") from exc
        if ki != k:
            raise ParameterError(f"k must be an integer sample index, got {k!r}")
        try:
            tf = float(t)
        except (TypeError, ValueError) as exc:
            raise ParameterError(f"t must be a number (s), got {t!r}") from exc
        return self._call(self._buffers, ki, tf)

    def _cost_to_es(self, g, t) -> None:
        self.cost.update(g, t, self._Jj)
        if self._shared:
            if self._shared_sum:
                self._J_row.fill(self._ones_n.dot(self._Jj))
            else:
                self._J_row.fill(self._Jj[self._shared_idx])

    # -- errors (slow path) ------------------------------------------------------------
    def _abort(self, init: bool) -> None:
        """Undo a first-step initialisation of a rejected step."""
        if init and not self._native:                  # the C step commits nothing on failure
            (self.kernel.xhat if self._fused else self.core.xhat)[...] = 0.0
            if not self._fused:
                self.core.abort()

    def _check_lengths(self, q, qd, q_ref, qd_ref, qdd_ref) -> None:
        """ParameterError naming the input if one is not of length ``n`` (every kernel's first check)."""
        n = self.n
        try:
            bad = len(q) != n or len(qd) != n or len(q_ref) != n or len(qd_ref) != n or len(qdd_ref) != n
        except TypeError:
            bad = True
        if bad:
            self._raise_shape(q, qd, q_ref, qd_ref, qdd_ref)

    def _raise_shape(self, *inputs):
        for name, x in zip(_INPUT_NAMES, inputs):
            shape = np.shape(x)
            if shape != (self.n,):
                raise ParameterError(f"{name} must have shape ({self.n},) (one value per joint), got {shape}")
        raise ParameterError(f"inputs must be float arrays of shape ({self.n},)")

    def _raise_nonfinite(self, init, t, *inputs):
        self._abort(init)
        if not math.isfinite(t):
            raise ParameterError(f"t must be finite, got {t!r}")
        for name, x in zip(_INPUT_NAMES, inputs):
            arr = np.asarray(x, dtype=float)
            if not np.isfinite(arr).all():
                joints = np.flatnonzero(~np.isfinite(arr)).tolist()
                raise ParameterError(f"{name} contains NaN or inf at joint(s) {joints}: {arr.tolist()}")
        raise SmcspoError("the controller state became non-finite (diverged); "
                          "check J, B, eps_o, eps_c and lambda_d for this plant")
