"""The orchestrator's step checks: the loop that checks and records every step, grants, and blames.

:class:`StepChecksMixin` (a base of :class:`~orchestrator.runtime.orchestrator.Orchestrator`)
takes each OBSERVATION batch (:meth:`StepChecksMixin._take`: the checks beyond the codec's),
records its steps, grants further (``W`` steps ahead of the checks; realtime:
``REALTIME_GRANT_WINDOW``), and ends the run on a missed deadline (naming the late role and
the step, :meth:`StepChecksMixin._blame`), a vanished participant or an ABORT.
"""

from __future__ import annotations

import time

import numpy as np

from smcspo.common.errors import ParticipantError, ProtocolError
from smcspo.orchestrator.runtime.protocol import COMMAND_FIELDS, REALTIME_GRANT_WINDOW, EndCode, MessageKind, Role
from smcspo.orchestrator.runtime.records import StepBlock, log_block
from smcspo.orchestrator.runtime.transport import Delivery, Presence

_F = {name: i for i, name in enumerate(COMMAND_FIELDS)}


class StepChecksMixin:
    """The per-step loop and its checks (see the module docstring)."""

    def _steps(self, Q, QREF, LAM, grant_wall, done_wall):
        cfg, keys, tr = self.config, self.keys, self.transport
        N, dt = cfg.n_steps, cfg.dt
        self._Q, self._QREF, self._LAM = Q, QREF, LAM
        self._grant_wall, self._done_wall = grant_wall, done_wall
        self._decode = self.codec.decode
        n = cfg.n_joints
        self._c_qref = 2 + (3 + _F["q_ref"]) * n
        self._c_lam = 2 + (3 + _F["lambda_d"]) * n
        self._c_xh1 = 2 + (3 + _F["xhat1"]) * n
        self._c_cost = 2 + (3 + _F["cost"]) * n
        self._produced = -1
        grant_msg = self.codec.grant
        put_grant = self._grant
        recv = tr.recv
        progress = self.progress
        pending = self._pending
        pop = pending.popleft
        take = self._take
        obs_key = keys.observation
        self._abort_keys = {keys.abort(Role.PLANT): Role.PLANT, keys.abort(Role.CONTROLLER): Role.CONTROLLER}
        self._hello_keys = {keys.hello(Role.PLANT): Role.PLANT, keys.hello(Role.CONTROLLER): Role.CONTROLLER}
        self._role_of = {keys.alive(Role.PLANT): Role.PLANT, keys.alive(Role.CONTROLLER): Role.CONTROLLER}
        deadline_s = cfg.step_deadline_s
        self._realtime = realtime = cfg.realtime
        self._window = REALTIME_GRANT_WINDOW if realtime else cfg.grant_window
        # a plant silent this long at a deadline is the late one (several missed heartbeats)
        self._silent_s = min(max(6 * cfg.report_idle_s, 0.3), deadline_s / 2)
        #: a wait that returns this much later than asked means this process was stopped or starved
        stalled_s = min(0.5, deadline_s / 4)
        now = time.perf_counter

        t_start = now()
        self._plant_heard = t_start
        self._granted = granted = min(N - 1, self._window - 1)
        grant_wall[:granted + 1] = t_start
        # the admitted sessions, on the grant key so that the plant has it before the first GRANT
        start = self.codec.start(self.sender_ids[Role.PLANT], self.sender_ids[Role.CONTROLLER])
        put_grant(start)
        self._next_start = t_start + 0.1
        put_grant(grant_msg(granted, granted * dt))
        last_progress = t_start
        next_progress = 500
        if progress is not None:
            progress(0, N)
        state = (self._done, self._produced)

        while self._done < N:
            # 1. every batch received so far (they land in ``pending``; _drain takes some too)
            while pending:
                take(*pop(), now())
            if (self._done, self._produced) != state:
                state = (self._done, self._produced)
                last_progress = t = now()
                done = self._done
                self._regrant(t)
                if progress is not None and (done >= next_progress or done == N):
                    progress(done, N)
                    next_progress = (done // 500 + 1) * 500
                if done >= N:
                    break
            # 2. wait for the next event (realtime too: the grants go out ahead of their slots and the
            # plant keeps the time, so the GRANT hop is on no step's critical path)
            timeout = last_progress + deadline_s - now()
            asked = now() + max(timeout, 0.0)
            ev = recv(timeout if timeout > 0 else 0.0)
            if ev is None:
                t = now()
                if t - asked > stalled_s:
                    # this process was stopped or starved past the deadline: the others may
                    # have been waiting for it; restart the clocks instead of blaming them
                    last_progress = self._plant_heard = t
                    continue
                if pending or t < last_progress + deadline_s:
                    continue
                # before blaming: what arrived meanwhile (receive threads starved under load)
                if self._drain(min(0.25, deadline_s / 4)):
                    continue
                done = self._done
                role, why = self._blame()
                return self._fail(EndCode.DEADLINE, role, done,
                                  f"{role.label} missed the {deadline_s} s deadline at step {done} {why}"), done
            kind = type(ev)
            if kind is Delivery:
                if ev.key == obs_key:  # in-process: batches come through the inbox
                    pending.append((ev.payload, ev.sender))
                    continue
                err = self._on_delivery(ev, start)
            elif kind is Presence:
                err = self._on_presence(ev)
            else:
                continue
            if err is not None:
                return err, self._done
        return None, self._done

    def _on_delivery(self, ev, start: bytes) -> ParticipantError | None:
        """A message on a key other than the observations' while the run steps: an ABORT ends
        the run; a HELLO (a late repetition: START again) or a version-2 HELLO is answered."""
        keys = self.keys
        key = ev.key
        abort_keys = self._abort_keys
        if key in abort_keys:
            self._drain(0.0)
            return self._on_abort(ev.payload, self._done, ev.sender, abort_keys[key])
        if key in self._hello_keys:
            # a late repetition of an admitted participant's HELLO is fine (it has not had its
            # first input yet: START again, in case it was lost); another session's is refused
            try:
                h = self._decode(ev.payload, MessageKind.HELLO)
                self._check_key_role(h.role, self._hello_keys[key], "HELLO")
                self._check_sender(h.role, ev.sender, "HELLO")
            except ProtocolError as exc:
                self._reject(exc)
                return None
            if time.perf_counter() >= self._next_start:
                self._grant(start)
                self._next_start = time.perf_counter() + 0.1
            return None
        if key == keys.legacy_hello:
            return self._on_legacy_hello(ev.payload)
        return None  # a late repetition of a participant's scenario description (diagnostic only)

    def _on_presence(self, ev) -> ParticipantError | None:
        """A participant's liveliness token vanished: the run ends, blaming it, at the step it had reached."""
        r = self._role_of.get(ev.key)
        if r is None or ev.alive:
            return None
        self._present.discard(ev.key)
        # the plant reports what it holds within report_idle_s of going idle: take it first
        self._drain(min(0.25, self.config.step_deadline_s))
        step = self._done
        return self._fail(EndCode.DIED, r, step, f"{r.label} died at step {step} (its liveliness token vanished)")

    def _take(self, payload: bytes, sender: str, now: float) -> bool:
        """Check one OBSERVATION batch and record its steps; False (and counted) if rejected.

        Checks beyond the codec's (magic, version, kind, run tag, length, finiteness,
        ``saturated``): it starts at the next unchecked step (no gap, duplicate or
        reordering), carries at most ``report_every`` steps, none beyond the grant, each
        at ``t_k = k dt`` exactly, and ``produced`` never goes back.
        """
        cfg = self.config
        k0 = self._done
        try:
            m = self._decode(payload, MessageKind.OBSERVATION, k0)
            self._check_sender(Role.PLANT, sender, "OBSERVATION")
            cnt = m.count
            last = k0 + cnt - 1
            if cnt > cfg.report_every:
                raise ProtocolError(f"OBSERVATION of {cnt} steps, more than report_every = {cfg.report_every}")
            if m.produced > self._granted:
                raise ProtocolError(f"OBSERVATION: sample {m.produced} was not granted (grant {self._granted})")
            if m.produced < self._produced:
                raise ProtocolError(f"OBSERVATION: produced {m.produced} < {self._produced} reported before")
            if last >= cfg.n_steps:
                raise ProtocolError(f"OBSERVATION: step {last} is past the run's {cfg.n_steps} steps")
            rec = m.records
            if cnt and not np.array_equal(rec[:, 0], np.arange(k0, k0 + cnt) * cfg.dt):
                raise ProtocolError(f"OBSERVATION steps {k0}..{last}: a time is not t_k = k dt")
        except ProtocolError as exc:
            self._reject(exc)
            return False
        self._produced = m.produced
        self._plant_heard = now
        if cnt == 0:
            if m.produced == k0 - 1 and k0 <= self._granted and k0 < cfg.n_steps:
                # an idle plant with every sample it made checked, though step k0 is granted: our
                # GRANT was lost on the way (or crossed this report): send it again
                self._grant(self.codec.grant(self._granted, self._granted * cfg.dt))
            return True
        n = cfg.n_joints
        a = 2
        q = rec[:, a:a + n]
        self._Q[k0:k0 + cnt] = q
        self._QREF[k0:k0 + cnt] = rec[:, self._c_qref:self._c_qref + n]
        self._LAM[k0:k0 + cnt] = rec[:, self._c_lam:self._c_lam + n]
        self._XH1[k0:k0 + cnt] = rec[:, self._c_xh1:self._c_xh1 + n]
        self._COST[k0:k0 + cnt] = rec[:, self._c_cost:self._c_cost + n]
        self._LAT[k0:k0 + cnt] = rec[:, 1]
        self._done_wall[k0:k0 + cnt] = now
        sink = self.sink
        if sink is not None:
            # columns (cnt, n) of the batch: 0 q, 1 qd, 2 tau_applied, then COMMAND_FIELDS from 3:
            # 3 tau, 4 tau_cmd, 5 saturated, 6 lambda_d, 7 lambda_hat, 8 cost, 9 cost_hp, 10 xhat1,
            # 11 xhat2, 12 xhat3, 13 psi_hat, 14 s_hat, 15 q_ref, 16 qd_ref, 17 qdd_ref
            v = [rec[:, a + i * n:a + (i + 1) * n] for i in range(18)]
            log_block(sink, StepBlock(
                k0, rec[:, 0], v[0], v[1], v[15], v[16], v[17], v[4], v[3], v[2],
                v[5] != 0.0, v[10], v[11], v[12], v[13], v[14], v[6], v[7], v[8], v[9],
                rec[:, 1], now - self._grant_wall[k0:k0 + cnt]))
        self._done = k0 + cnt
        return True

    def _drain(self, seconds: float) -> bool:
        """Take the OBSERVATION batches arriving within ``seconds`` (before blaming a participant);
        True if the run advanced (a step checked or the plant's ``produced`` moved)."""
        end = time.perf_counter() + seconds
        obs_key, pending = self.keys.observation, self._pending
        before = (self._done, self._produced)
        while True:
            while pending:
                self._take(*pending.popleft(), time.perf_counter())
            remaining = end - time.perf_counter()
            if remaining <= 0:
                return (self._done, self._produced) != before
            ev = self.transport.recv(remaining)
            if type(ev) is Delivery and ev.key == obs_key:
                pending.append((ev.payload, ev.sender))

    def _regrant(self, t: float) -> None:
        """After checking up to step ``done - 1``: grant up to ``done - 1 + W`` (realtime: the plant
        releases each granted step at its own clock's slot)."""
        cfg = self.config
        N, done = cfg.n_steps, self._done
        if done >= N:
            return
        horizon = min(N - 1, done - 1 + self._window)
        if horizon > self._granted:
            self._grant_wall[self._granted + 1:horizon + 1] = t
            self._grant(self.codec.grant(horizon, horizon * cfg.dt))
            self._granted = horizon

    def _blame(self) -> tuple[Role, str]:
        """Who is late at a deadline, and why (the run is at step ``done``).

        The plant reports at least every ``report_idle_s`` while it waits (a heartbeat): silent
        for several of them, it is frozen or stuck in a step; reporting, with sample ``done``
        published, it waits for the controller's command; else sample ``done`` is missing."""
        done = self._done
        silent = time.perf_counter() - self._plant_heard
        if silent > self._silent_s:
            return Role.PLANT, f"(no sample {done}; nothing from the plant for {silent:.2f} s)"
        if self._produced >= done:  # the plant published sample `done`; its command is missing
            return Role.CONTROLLER, f"(no command {done} reached the plant)"
        return Role.PLANT, f"(no sample {done})"
