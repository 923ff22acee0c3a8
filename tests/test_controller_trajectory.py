"""Reference trajectories: CubicTrajectory (hold, cubic move, hold) and ConstantTrajectory."""

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from smcspo.common.errors import ParameterError
from smcspo.controller.trajectory import ConstantTrajectory, CubicTrajectory

Q0 = np.radians([45.0, -45.0, -45.0, 0.0, 90.0, 0.0])   # the paper's Indy-7 experiment
Q1 = np.zeros(6)


def test_cubic_hold_move_hold_and_end_conditions():
    tr = CubicTrajectory(Q0, Q1, t_hold=1.0, t_move=5.0)
    for t in (0.0, 0.5, 1.0):
        q, qd, qdd = tr.sample(t)
        assert_array_equal(q, Q0)
        assert_array_equal(qd, 0.0)
        assert_array_equal(qdd, 0.0)
    for t in (6.0, 7.5):
        q, qd, qdd = tr.sample(t)
        assert_array_equal(q, Q1)
        assert_array_equal(qd, 0.0)
    q, qd, qdd = tr.sample(3.5)                              # midpoint: half way, peak speed 1.5 d/T
    assert_allclose(q, (Q0 + Q1) / 2, atol=1e-15)
    assert_allclose(qd, 1.5 * (Q1 - Q0) / 5.0, rtol=1e-12)
    assert_allclose(qdd, 0.0, atol=1e-15)
    # near the ends the position and velocity are continuous (velocity -> 0)
    qa, qda, _ = tr.sample(1.0 + 1e-6)
    assert_allclose(qa, Q0, atol=1e-10)
    assert np.abs(qda).max() < 1e-5


def test_cubic_derivatives_are_consistent():
    """qd and qdd equal central differences of q and qd (error O(h^2) = 1e-10 for h = 1e-5)."""
    tr = CubicTrajectory(Q0, Q1, t_hold=0.5, t_move=2.0)
    h = 1e-5
    for t in np.linspace(0.6, 2.4, 7):
        qp, qdp, _ = tr.sample(t + h)
        qm, qdm, _ = tr.sample(t - h)
        _, qd, qdd = tr.sample(t)
        assert_allclose(qd, (qp - qm) / (2 * h), atol=1e-8)
        assert_allclose(qdd, (qdp - qdm) / (2 * h), atol=1e-8)


def test_fresh_arrays_and_constant():
    tr = CubicTrajectory(Q0, Q1, 0.0, 1.0)
    a = tr.sample(0.0)[0]
    a[:] = 99.0
    assert_array_equal(tr.sample(0.0)[0], Q0)
    c = ConstantTrajectory([0.1, 0.2])
    q, qd, qdd = c.sample(3.0)
    assert_array_equal(q, [0.1, 0.2])
    assert_array_equal(qd, 0.0)


@pytest.mark.parametrize("kwargs, name", [
    (dict(q_start=Q0, q_goal=np.zeros(5), t_hold=0.0, t_move=1.0), "q_goal"),
    (dict(q_start=Q0, q_goal=Q1, t_hold=-1.0, t_move=1.0), "t_hold"),
    (dict(q_start=Q0, q_goal=Q1, t_hold=0.0, t_move=0.0), "t_move"),
    (dict(q_start=[np.nan] * 6, q_goal=Q1, t_hold=0.0, t_move=1.0), "q_start"),
])
def test_bad_trajectory_parameters(kwargs, name):
    with pytest.raises(ParameterError, match=name):
        CubicTrajectory(**kwargs)


@pytest.mark.parametrize("traj", [
    CubicTrajectory(np.array([0.1, -0.4, 1.2]), np.array([0.9, 0.3, -0.5]), 0.3, 1.7),
    CubicTrajectory(np.array([0.0, 1.0]), np.array([1.0, 0.0]), 0.0, 0.01),
    ConstantTrajectory(np.array([0.2, -0.7, 0.0, 3.0])),
])
def test_sample_many_is_bit_identical_to_sample_per_time(traj):
    """The controller participant takes the reference from sample_many blocks: same bits as sample(t)."""
    t = np.arange(0, 1400) * 0.002  # across hold, move and hold, on the dt grid as in a run
    block = traj.sample_many(t)
    assert block.shape == (len(t), 3, traj.n)
    for i in range(len(t)):
        assert_array_equal(block[i], np.stack(traj.sample(float(t[i]))), strict=True)


def test_controller_participant_reference_blocks_match_the_trajectory():
    from smcspo.orchestrator.runtime.participants import REF_BLOCK, ControllerParticipant, ParticipantConfig
    from smcspo.orchestrator.runtime.transport import InProcessBus

    traj = CubicTrajectory(np.array([0.1, -0.4]), np.array([0.9, 0.3]), 0.2, 1.0)
    cfg = ParticipantConfig("ref-blocks", bytes(32), ("a", "b"), 0.002)
    class NoController:
        def step(self, *args):
            raise AssertionError("not stepped here")

    part = ControllerParticipant(InProcessBus().endpoint(), cfg, controller=NoController(), trajectory=traj)
    part.on_start()
    for k in list(range(0, 2 * REF_BLOCK + 3)) + [5, 4000]:  # block edges, a step back, far ahead
        t = k * 0.002
        assert_array_equal(np.stack(part._reference(k, t)), np.stack(traj.sample(t)))
    assert_array_equal(np.stack(part._reference(7, 0.0141)), np.stack(traj.sample(0.0141)))  # off the grid


def test_the_next_reference_block_is_computed_after_the_command_that_ends_a_block():
    # the controller participant computes REF_BLOCK steps of reference at once; the next block is
    # computed right after the COMMAND of a block's last step, not when the next SAMPLE arrives
    from smcspo.orchestrator.runtime.participants import REF_BLOCK, ControllerParticipant, ParticipantConfig
    from smcspo.orchestrator.runtime.protocol import Codec, Role
    from smcspo.orchestrator.runtime.transport import InProcessBus

    calls = []

    class Counting(CubicTrajectory):
        def sample_many(self, t):
            calls.append(int(round(t[0] / 0.002)))
            return super().sample_many(t)

    class IntoFrame:
        def step(self, *args):
            raise AssertionError("step_into is used")

        def step_into(self, k, t, q, qd, q_ref, qd_ref, qdd_ref, rows):
            rows[...] = 0.0

    traj = Counting(np.array([0.1, -0.4]), np.array([0.9, 0.3]), 0.2, 1.0)
    cfg = ParticipantConfig("ref-blocks", bytes(32), ("a", "b"), 0.002)
    part = ControllerParticipant(InProcessBus().endpoint(), cfg, controller=IntoFrame(), trajectory=traj)
    part.on_start()
    part._peer_id = "plant"  # as START would have admitted it
    plant = Codec("ref-blocks", 2, Role.PLANT)
    z = np.zeros(2)
    for k in range(REF_BLOCK + 2):
        part.on_input(part.keys.sample, plant.sample(k, k * 0.002, z, z, z), "plant")
        if k == REF_BLOCK - 1:
            assert calls == [0, REF_BLOCK]  # after COMMAND REF_BLOCK - 1, before SAMPLE REF_BLOCK
    assert calls == [0, REF_BLOCK] and part.next_k == REF_BLOCK + 2
