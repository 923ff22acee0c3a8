"""The joint-reference FMU (fmu/reference): a valid FMU whose outputs are CubicTrajectory's, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from smcspo.common.errors import FmuError
from smcspo.controller.trajectory import CubicTrajectory


@pytest.fixture(scope="module")
def reference_fmu():
    from smcspo.fmu.reference_fmu import build_reference_fmu

    return build_reference_fmu()


def test_reference_fmu_is_valid(reference_fmu):
    from smcspo.plant.fmi import validate_fmu

    assert validate_fmu(reference_fmu) == []


def _run(path, start, goal, t_hold, t_move, steps, dt=0.002):
    from smcspo.plant.fmi import FmuInstance, read_fmu

    info = read_fmu(path, validate=False)
    vr = lambda b, n: [info.variables[f"{b}[{j + 1}]"].value_reference for j in range(n)]  # noqa: E731
    n = len(start)
    inst = FmuInstance(info, instance_name="reference")
    out = []
    try:
        inst.instantiate()
        inst.enter_initialization(0.0)
        inst.set_real(vr("q_start", n) + vr("q_goal", n) + [info.variables["t_hold"].value_reference,
                                                           info.variables["t_move"].value_reference],
                      list(start) + list(goal) + [t_hold, t_move])
        outs = vr("q_ref", n) + vr("qd_ref", n) + vr("qdd_ref", n)
        out.append(inst.get_real(outs))  # Initialization Mode: the values at the start time
        inst.exit_initialization()
        for k in range(steps - 1):
            inst.do_step(k * dt, dt)
            out.append(inst.get_real(outs))
        with pytest.raises(FmuError, match="differs from the first one"):
            inst.do_step((steps - 1) * dt, 2 * dt)
        inst.terminate()
        with pytest.raises(FmuError, match="only allowed in step mode"):
            inst.terminate()
    finally:
        inst.free()
    return np.array(out).reshape(steps, 3, n)


def test_reference_fmu_outputs_are_the_cubic_trajectory_bit_for_bit(reference_fmu):
    """t_k = k dt (not a sum of steps, which drifts by ulps and would move the acceleration
    jump at t_hold by one step): the same numbers as CubicTrajectory.sample_many."""
    start = np.deg2rad([0.0, 75.0, 0.0, -30.0, 0.0, 30.0, 0.0])
    goal = np.deg2rad([20.0, 15.0, -20.0, -75.0, 20.0, 60.0, 30.0])
    steps = 3600  # past the end of the move (6 s)
    got = _run(reference_fmu, start, goal, 1.0, 5.0, steps)
    want = CubicTrajectory(start, goal, 1.0, 5.0).sample_many(np.arange(steps) * 0.002)
    assert_array_equal(got, want)
    assert np.abs(want[:, 2]).max() > 0.1  # it moved (acceleration jumps included)
