"""The in-process fast path: one thread hands arrays straight to the controller and the plant.

``smcspo run --in-process``, ``smcspo tune``, ``smcspo paper`` and the benches
run the whole lock-step loop in this process. The message path
(:func:`orchestrator.runtime.participants.run_in_process`: three threads, every
step encoded, queued, decoded and checked) costs about 250 us per step here,
20 times the plant and the controller themselves. This module runs the same
exchange on one thread with no message at all, and keeps what the protocol
promises:

- the same order: sample ``k`` (``plant.reset`` for ``k = 0``, else
  ``plant.step(tau_{k-1})``, or ``tau_{k-2}`` with one step of actuation delay),
  then ``COMMAND k`` from the controller at ``t_k = k dt``, with the
  reference of the same block computation (``trajectory.sample_many``) as the
  controller participant;
- the same checks: every value of sample ``k`` is finite before the controller
  sees it, every value of command ``k`` is finite and ``saturated`` is 0 or 1
  before the plant gets ``tau_k``; a failing check ends the run with a
  :class:`~common.errors.ParticipantError` naming the participant and the step
  (the message path rejects the message and ends at the deadline);
- the same failure handling: a plant or controller raising ends the run as
  that participant's ABORT does (``"<role> failed at step k: <Type>:
  <message>"``, code ``PARTICIPANT_ERROR``); the steps completed
  before are recorded and returned; an interrupt closes the sink "interrupted";
- the same records: each step's row holds ``t``, the exchange latency, sample
  ``k`` and the 15 COMMAND arrays, in the OBSERVATION record layout, handed to
  the sink as :class:`~orchestrator.runtime.records.StepBlock` s (float64 as
  the wire carries them: the trajectory is bit-identical to the message path's).

Per step the loop does one plant call and one controller call (FMUs: one
foreign call per direction per step each, through :mod:`plant.fmi`), two
finiteness checks of one dot product each and one perf_counter; blocks of
:data:`BLOCK` steps are checked for ``saturated`` and recorded at once.

Plant-side effects go through the plant or through :class:`PlantStage`. A
plant wrapper (``FaultyPlant``, ``ImperfectPlant``: they forward unknown
attributes to the plant they wrap) is stepped through its own ``step``: the
wrapped plant's ``step_into`` or native loop is used only when the object's
own class defines it (:func:`own_method`). Per-step hooks given to the stage:
each hook's ``on_command(k, tau) -> tau`` sees the torque the plant is about
to apply for step ``k`` and ``on_sample(k, sample) -> sample`` the sample
``k`` it produced, in the order given; the loop calls the stage, never the
plant directly.
"""

from __future__ import annotations

import math
import time
from typing import Callable, NamedTuple, Sequence

import numpy as np

from smcspo.common.errors import ParticipantError
from smcspo.orchestrator.runtime.orchestrator import OrchestratorConfig, RunResult
from smcspo.orchestrator.runtime.protocol import COMMAND_FIELDS, EndCode, Role, observation_record_size
from smcspo.orchestrator.runtime.records import StepBlock, log_block

#: Steps per recorded block (and per reference block).
BLOCK = 256

_F = {name: i for i, name in enumerate(COMMAND_FIELDS)}


def own_method(obj, name: str):
    """``obj.name`` if ``obj``'s own class defines it, else None.

    A wrapper that forwards unknown attributes to what it wraps (``__getattr__``: a plant
    with faults or imperfections) must not have the wrapped object's fast method called
    past its own ``step``.
    """
    return getattr(obj, name) if getattr(type(obj), name, None) is not None else None


class PlantStage:
    """The plant as the fast loop drives it: reset, then one step per command, with its hooks.

    Parameters
    ----------
    plant : plant.base.Plant
    q0, qd0 : array
        Start state, rad and rad/s.
    actuation_delay_steps : int
        0: sample ``k+1`` comes from ``tau_k``; 1: from ``tau_{k-1}`` (``tau_{-1} = 0``).
    hooks : sequence
        Objects with optional ``on_command(k, tau) -> tau`` (``k``: the command's step,
        ``tau`` N m, before the plant applies it) and ``on_sample(k, sample) -> sample``
        (a :class:`plant.base.PlantSample`, ``k`` its step), called in order. With no
        hooks the plant is called directly.
    """

    def __init__(self, plant, q0, qd0, actuation_delay_steps: int = 0, hooks: Sequence = ()):
        if actuation_delay_steps not in (0, 1):
            raise ParticipantError("actuation_delay_steps must be 0 or 1")
        self.plant = plant
        self.q0 = np.asarray(q0, dtype=float)
        self.qd0 = np.asarray(qd0, dtype=float)
        self.delay = actuation_delay_steps
        self._cmd = [h.on_command for h in hooks if getattr(h, "on_command", None) is not None]
        self._smp = [h.on_sample for h in hooks if getattr(h, "on_sample", None) is not None]
        self._tau_prev = np.zeros(plant.n_joints)

    def reset(self):
        """Sample 0."""
        s = self.plant.reset(self.q0, self.qd0)
        for f in self._smp:
            s = f(0, s)
        return s

    def step_fn(self) -> Callable:
        """``step(k, tau_k, out)``: sample ``k+1``'s ``q``, ``qd``, ``tau_applied`` into ``out`` (``(3 n,)``).

        With no hooks and no delay this is the plant's own ``step_into`` when it has one
        (no :class:`~plant.base.PlantSample` per step), else ``step``.
        """
        plant, n = self.plant, self.plant.n_joints
        step = plant.step
        into = own_method(plant, "step_into")
        if not (self.delay or self._cmd or self._smp):
            if into is not None:
                return lambda k, tau, out: into(tau, out)

            def plain(k, tau, out):
                s = step(tau)
                out[:n], out[n:2 * n], out[2 * n:] = s.q, s.qd, s.tau_applied
            return plain
        cmd, smp = self._cmd, self._smp

        def staged(k, tau, out):
            for f in cmd:
                tau = f(k, tau)
            if self.delay:
                tau, self._tau_prev = self._tau_prev, tau
            s = step(tau)
            for f in smp:
                s = f(k + 1, s)
            out[:n], out[n:2 * n], out[2 * n:] = s.q, s.qd, s.tau_applied

        return staged


def run_fast(orch_config: OrchestratorConfig, plant, q0, qd0, controller, trajectory, *, sink=None,
             progress=None, actuation_delay_steps: int = 0, plant_hooks: Sequence = (),
             pacer=None, log=None, native: bool = True) -> RunResult:
    """Run one lock-step run on this thread; return the :class:`RunResult` the message path returns.

    ``orch_config`` gives ``n_steps``, ``dt``, the joints and the run id;
    ``controller`` is ``step(k, t, q, qd, q_ref, qd_ref, qdd_ref) -> ControlOutput``
    (and ``step_into(..., out)`` when it has one: it writes the 12 ``ControlOutput``
    rows into the step's record directly); ``trajectory`` is ``sample(t)`` (and
    ``sample_many(ts)``). ``pacer`` (realtime): an
    :class:`orchestrator.runtime.pacer.Pacer`; step ``k`` starts at its slot
    ``t_start + k dt``. ``native``: run the steps of an FMU controller with an FMU plant
    in C (:mod:`orchestrator.runtime.fmu_pair`) when nothing Python-side runs per step
    (no hook, delay or pacer). ``sink`` and ``progress`` as for the
    :class:`~orchestrator.runtime.orchestrator.Orchestrator`.
    """
    cfg = orch_config
    if cfg.n_steps < 1:
        raise ParticipantError(f"n_steps must be >= 1, got {cfg.n_steps}")
    n = cfg.n_joints
    if plant.n_joints != n:
        raise ParticipantError(f"plant has {plant.n_joints} joints, the run expects {n}")
    N, dt = cfg.n_steps, cfg.dt
    deadline_s = cfg.step_deadline_s  # a step (controller or plant) that returns later than this ends the run
    rec = observation_record_size(n)  # t, latency, q, qd, tau_applied, the 15 COMMAND arrays
    c_s, c_c = 2, 2 + 3 * n           # first column of the sample, of the command
    grant_wall, done_wall = np.zeros(N), np.zeros(N)
    zs, zc = np.zeros(3 * n), np.zeros(15 * n)
    now = time.perf_counter
    stage = PlantStage(plant, q0, qd0, actuation_delay_steps, plant_hooks)
    plant_step = stage.step_fn()
    step_into = own_method(controller, "step_into")
    step = controller.step

    state = {"done": 0, "block": None, "k0": 0}
    error: ParticipantError | None = None
    fail = _fail
    kept = _Kept(N, n, sink, grant_wall, done_wall, state)
    emit, bad_saturated, c_sat = kept.emit, kept.bad_saturated, kept.c_sat

    nxt = np.empty(3 * n)  # the next sample's q, qd, tau_applied (the plant writes it)
    loop = _Loop(pacer, grant_wall, done_wall, nxt, zs, zc, step_into, step, plant_step, deadline_s, N)
    pair = None
    if progress is not None:
        progress(0, N)
    wall0 = now()
    k = 0
    try:
        try:
            s0 = stage.reset()
            nxt[:n], nxt[n:2 * n], nxt[2 * n:] = s0.q, s0.qd, s0.tau_applied
        except Exception as exc:  # noqa: BLE001
            error = fail(EndCode.PARTICIPANT_ERROR, Role.PLANT, 0,
                         f"plant failed at step 0: {type(exc).__name__}: {exc}")
        if pacer is not None:
            pacer.start()  # step 0's slot: when the loop reaches it
        if error is None and pacer is None and not actuation_delay_steps and not plant_hooks and native:
            from smcspo.orchestrator.runtime.fmu_pair import FmuPairLoop
            pair = FmuPairLoop.maybe(plant, controller, n, dt, N)  # after reset: the plant's binding exists
        next_progress = 500
        while error is None and k < N:
            # ---- a block of steps k0 .. k0+m-1: every per-step view made at once
            k0 = k
            m = min(BLOCK, N - k0)
            rows = np.empty((m, rec))
            state["block"], state["k0"] = rows, k0
            ts = np.arange(k0, k0 + m) * dt  # t_k = k dt, as the plant stamps its samples
            ref = _fill_times_and_reference(rows, ts, c_c, n, trajectory)
            if pair is not None:  # both FMUs: the block in one C call
                done_m, stop = pair.block(k0, m, rows, nxt, grant_wall, done_wall)
                k = k0 + done_m
                if stop is not None:
                    error = _pair_error(stop, k)
            else:
                views = zip(ts.tolist(), rows, list(rows[:, c_s:c_c]), list(rows[:, c_s:c_s + n]),
                            list(rows[:, c_s + n:c_s + 2 * n]), list(ref[:, 0]), list(ref[:, 1]),
                            list(ref[:, 2]), list(rows[:, c_c:c_c + 12 * n].reshape(m, 12, n)), list(rows[:, c_c:]),
                            list(rows[:, c_c:c_c + n]))
                k, error = _python_steps(views, k, loop)
            m_done = k - k0
            bad = bad_saturated(rows, m_done)
            if bad >= 0:
                error, m_done = _saturated_error(rows, bad, k0, c_sat, n), bad
            emit(rows, k0, m_done, now())
            state["block"] = None
            if progress is not None and (state["done"] >= next_progress or state["done"] == N):
                progress(state["done"], N)
                next_progress = (state["done"] // 500 + 1) * 500
    except BaseException as exc:  # KeyboardInterrupt, SystemExit (SIGTERM): keep the steps completed
        _keep_completed(state, k, emit, bad_saturated, sink, log, exc)
        raise
    done = state["done"]
    wall = now() - (grant_wall[0] if done else wall0)
    result = RunResult(cfg, done, wall, kept.Q[:done], kept.QREF[:done], kept.LAM[:done], grant_wall[:done],
                       done_wall[:done], {}, error, getattr(error, "code", EndCode.OK),
                       getattr(error, "role", Role.NONE), xhat1=kept.XH1[:done], cost=kept.COST[:done])
    if sink is not None:
        sink.close(result.status)
    return result


def _fill_times_and_reference(rows: np.ndarray, ts: np.ndarray, c_c: int, n: int, trajectory) -> np.ndarray:
    """Write each step's time and reference (q_ref, qd_ref, qdd_ref) into the block's rows; the
    reference's view ``(m, 3, n)``."""
    rows[:, 0] = ts
    ref = rows[:, c_c + 12 * n:].reshape(len(ts), 3, n)
    ref_many = getattr(trajectory, "sample_many", None)
    if ref_many is not None:
        ref[:] = ref_many(ts)
    else:
        for i, t in enumerate(ts.tolist()):
            ref[i] = trajectory.sample(t)
    return ref


def _saturated_error(rows: np.ndarray, bad: int, k0: int, c_sat: int, n: int) -> ParticipantError:
    """The error of a command whose ``saturated`` is not 0/1 (row ``bad`` of the block from step ``k0``)."""
    kb = k0 + bad
    sat = rows[bad, c_sat:c_sat + n]
    return _fail(EndCode.PARTICIPANT_ERROR, Role.CONTROLLER, kb,
                 f"controller failed at step {kb}: command {kb}: 'saturated' must be 0 or 1, got {sat.tolist()}")


class _Kept:
    """What :func:`run_fast` keeps of each completed block: q, q_ref, lambda_d, xhat1 and the cost per
    step (arrays of ``(N, n)``), and the block given to the sink; ``state["done"]`` the steps kept."""

    def __init__(self, N: int, n: int, sink, grant_wall: np.ndarray, done_wall: np.ndarray, state: dict):
        self.n, self.sink, self.grant_wall, self.done_wall, self.state = n, sink, grant_wall, done_wall, state
        c_s, c_c = 2, 2 + 3 * n           # first column of the sample, of the command
        self.c_s, self.c_qref, self.c_lam = c_s, c_c + _F["q_ref"] * n, c_c + _F["lambda_d"] * n
        self.c_sat, self.c_xh1, self.c_cost = c_c + _F["saturated"] * n, c_c + _F["xhat1"] * n, c_c + _F["cost"] * n
        self.Q, self.QREF, self.LAM = np.zeros((N, n)), np.zeros((N, n)), np.zeros((N, n))
        self.XH1, self.COST = np.zeros((N, n)), np.zeros((N, n))

    def emit(self, rows: np.ndarray, k0: int, m: int, t_done: float) -> None:
        """Steps ``k0 .. k0+m-1`` are complete: keep q, q_ref, lambda_d; give them to the sink."""
        n, c_s, r = self.n, self.c_s, rows[:m]
        self.Q[k0:k0 + m] = r[:, c_s:c_s + n]
        self.QREF[k0:k0 + m] = r[:, self.c_qref:self.c_qref + n]
        self.LAM[k0:k0 + m] = r[:, self.c_lam:self.c_lam + n]
        self.XH1[k0:k0 + m] = r[:, self.c_xh1:self.c_xh1 + n]
        self.COST[k0:k0 + m] = r[:, self.c_cost:self.c_cost + n]
        if self.sink is not None:
            v = [r[:, c_s + i * n:c_s + (i + 1) * n] for i in range(18)]
            log_block(self.sink, StepBlock(
                k0, r[:, 0], v[0], v[1], v[15], v[16], v[17], v[4], v[3], v[2],
                v[5] != 0.0, v[10], v[11], v[12], v[13], v[14], v[6], v[7], v[8], v[9],
                r[:, 1], self.done_wall[k0:k0 + m] - self.grant_wall[k0:k0 + m]))
        self.state["done"] = k0 + m

    def bad_saturated(self, rows: np.ndarray, m: int) -> int:
        """Index of the first of ``rows[:m]`` whose ``saturated`` is not 0/1, else -1."""
        sat = rows[:m, self.c_sat:self.c_sat + self.n]
        ok = ((sat == 0.0) | (sat == 1.0)).all(axis=1)
        return -1 if ok.all() else int(np.argmin(ok))


class _Loop(NamedTuple):
    """What the Python-side step loop of :func:`run_fast` works with (its arrays and callables)."""

    pacer: object
    grant_wall: np.ndarray
    done_wall: np.ndarray
    nxt: np.ndarray
    zs: np.ndarray
    zc: np.ndarray
    step_into: object
    step: object
    plant_step: object
    deadline_s: float
    N: int


def _fail(code: EndCode, role: Role, k: int, message: str) -> ParticipantError:
    """The error that ends the run at step ``k``, blamed on ``role`` with end code ``code``."""
    err = ParticipantError(message)
    err.code, err.role, err.step = code, role, k
    return err


def _pair_error(stop, k: int) -> ParticipantError:
    """The error of a block the C loop of both FMUs stopped at step ``k`` (``stop``: role, what, exception)."""
    role, what, exc = stop
    if what == "sample":
        msg = f"sample {k} carries a NaN or inf value"
    elif what == "command":
        msg = f"command {k} carries a NaN or inf value"
    else:
        msg = f"{type(exc).__name__}: {exc}"
    return _fail(EndCode.PARTICIPANT_ERROR, Role.PLANT if role == "plant" else Role.CONTROLLER,
                 k, f"{role} failed at step {k}: {msg}")


def _python_steps(views, k: int, loop: _Loop) -> tuple[int, ParticipantError | None]:
    """Run the steps of one block in Python (``views``: each step's slices of the block's rows): the
    controller's step, its checks (finite values, the deadline), then the plant's step; return the
    next step and the error that stopped the block (None: the block is complete)."""
    pacer, grant_wall, done_wall, nxt, zs, zc = loop.pacer, loop.grant_wall, loop.done_wall, loop.nxt, loop.zs, loop.zc
    step_into, step, plant_step, deadline_s, N = loop.step_into, loop.step, loop.plant_step, loop.deadline_s, loop.N
    isfinite = math.isfinite
    now = time.perf_counter
    fail = _fail
    error = None
    for t, row, smp, q, qd, q_ref, qd_ref, qdd_ref, ctl, cmd, tau in views:
        grant_wall[k] = pacer.wait(k) if pacer is not None else now()
        smp[:] = nxt  # sample k
        if not isfinite(smp.dot(zs)):
            error = fail(EndCode.PARTICIPANT_ERROR, Role.PLANT, k,
                         f"plant failed at step {k}: sample {k} carries a NaN or inf value")
            break
        t_in = now()
        try:
            if step_into is not None:
                step_into(k, t, q, qd, q_ref, qd_ref, qdd_ref, ctl)
            else:
                out = step(k, t, q, qd, q_ref, qd_ref, qdd_ref)
                ctl[:] = (out.tau, out.tau_cmd, np.asarray(out.saturated, dtype=float), out.lambda_d,
                          out.lambda_hat, out.cost, out.cost_hp, out.xhat1, out.xhat2, out.xhat3,
                          out.psi_hat, out.s_hat)
        except Exception as exc:  # noqa: BLE001 - as the participant's ABORT (SmcspoError) or death
            error = fail(EndCode.PARTICIPANT_ERROR, Role.CONTROLLER, k,
                         f"controller failed at step {k}: {type(exc).__name__}: {exc}")
            break
        t_out = now()
        row[1] = t_out - t_in
        if t_out - t_in > deadline_s:  # a step that returns late is blamed as the message path blames it
            error = fail(EndCode.DEADLINE, Role.CONTROLLER, k,
                         f"controller missed the {deadline_s} s deadline at step {k} "
                         f"(its step took {t_out - t_in:.3g} s)")
            break
        if not isfinite(cmd.dot(zc)):
            error = fail(EndCode.PARTICIPANT_ERROR, Role.CONTROLLER, k,
                         f"controller failed at step {k}: command {k} carries a NaN or inf value")
            break
        done_wall[k] = t_out
        k += 1
        if k < N:
            try:
                plant_step(k - 1, tau.copy(), nxt)
            except Exception as exc:  # noqa: BLE001
                error = fail(EndCode.PARTICIPANT_ERROR, Role.PLANT, k,
                             f"plant failed at step {k}: {type(exc).__name__}: {exc}")
                break
            t_plant = now() - t_out
            if t_plant > deadline_s:
                error = fail(EndCode.DEADLINE, Role.PLANT, k,
                             f"plant missed the {deadline_s} s deadline at step {k} "
                             f"(its step took {t_plant:.3g} s)")
                break
    return k, error


def _keep_completed(state: dict, k: int, emit, bad_saturated, sink, log, exc: BaseException) -> None:
    """An interrupted run (KeyboardInterrupt, SystemExit): give the sink the steps of the open block
    that completed, close it as interrupted, say so."""
    rows_open, kb0 = state["block"], state["k0"]
    if rows_open is not None and k > kb0 and bad_saturated(rows_open, k - kb0) < 0:
        try:
            emit(rows_open, kb0, k - kb0, time.perf_counter())
        except BaseException:  # noqa: BLE001 - the original exception wins
            pass
    if sink is not None:
        try:
            sink.close("interrupted")
        except BaseException:  # noqa: BLE001
            pass
    if log is not None:
        log(f"in-process run interrupted ({type(exc).__name__})")
