"""The armature PyBullet plant and ExactModel (orchestrator/experiments/paper_plant.py) against PyBullet's own model."""

from __future__ import annotations

import numpy as np
from numpy.testing import assert_allclose

from smcspo.orchestrator.experiments.paper_plant import ExactModel
from smcspo.plant.pybullet_plant import PyBulletOptions, PyBulletPlant

ARM = np.array([1.0, 1.0, 0.5, 0.5, 0.2, 0.2, 0.2])


def test_one_step_follows_the_armature_dynamics():
    inner = PyBulletPlant("kuka_iiwa")
    model = ExactModel("kuka_iiwa", ARM)
    p = PyBulletPlant("kuka_iiwa", options=PyBulletOptions(armature=ARM.tolist()))
    try:
        q0 = np.radians([10.0, 60.0, -20.0, -40.0, 30.0, 20.0, 10.0])
        qd0 = np.array([0.3, -0.2, 0.1, 0.4, -0.5, 0.2, 0.1])
        p.reset(q0, qd0)
        tau = np.array([5.0, -30.0, 2.0, 10.0, 0.5, -0.3, 0.1])
        s = p.step(tau)
        qdd = np.linalg.solve(model.mass_matrix(q0), tau - model.bias(q0, qd0))
        # PyBullet's semi-implicit Euler: qd1 = qd0 + dt qdd(t0), q1 = q0 + dt qd1 (exact up to rounding)
        assert_allclose(s.qd, qd0 + p.dt * qdd, rtol=0, atol=1e-9)
        assert_allclose(s.q, q0 + p.dt * s.qd, rtol=0, atol=1e-9)
        assert_allclose(s.tau_applied, tau)
        # the armature slows every joint down compared to the rigid arm
        rigid = np.linalg.solve(inner.mass_matrix(q0), tau - model.bias(q0, qd0))
        assert not np.allclose(qdd, rigid)
    finally:
        p.close()
        inner.close()
        model.close()


def test_exact_model_adds_the_armature_to_the_diagonal():
    model = ExactModel("indy7", 0.5)
    inner = PyBulletPlant("indy7")
    try:
        q = np.radians([45.0, -45.0, -45.0, 0.0, 90.0, 0.0])
        assert_allclose(model.mass_matrix(q) - inner.mass_matrix(q), 0.5 * np.eye(6), atol=1e-12)
    finally:
        model.close()
        inner.close()
