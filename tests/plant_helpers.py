"""What the plant and FMU tests share: driving a plant open loop, and the model description of a
one-variable FMU made by a test (tests/test_imperfections.py, test_plant_pybullet.py,
test_fmu_build.py, test_fmu_plant.py)."""

import numpy as np


def drive(plant, q0, taus, qd0=0.0):
    """Reset ``plant`` to ``q0`` (rad) and ``qd0`` (rad/s) and step it with each torque of ``taus`` (N m);
    each may be one number for every joint.

    Returns ``(q, qd, tau_applied)``, each ``(m + 1, n)``: the reset's sample first, then one row
    per step.
    """
    n = plant.n_joints
    s = plant.reset(np.broadcast_to(q0, (n,)).astype(float), np.broadcast_to(qd0, (n,)).astype(float))
    q, qd, ta = [s.q], [s.qd], [s.tau_applied]
    for tau in taus:
        s = plant.step(np.broadcast_to(tau, (n,)).astype(float))
        q.append(s.q)
        qd.append(s.qd)
        ta.append(s.tau_applied)
    return np.array(q), np.array(qd), np.array(ta)


def one_input_model_description(model: str, guid: str, interface: str, input_name: str, vr: int,
                                attrs: str = "") -> str:
    """An FMI 2.0 ``modelDescription.xml`` with one continuous Real input (start 0) and nothing else:
    ``interface`` is ``CoSimulation`` or ``ModelExchange`` (model identifier = ``model``), ``attrs``
    more attributes of ``<fmiModelDescription>``."""
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="{model}" guid="{guid}"{attrs}>
  <{interface} modelIdentifier="{model}"/>
  <ModelVariables>
    <ScalarVariable name="{input_name}" valueReference="{vr}" causality="input" variability="continuous">
      <Real start="0"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure/>
</fmiModelDescription>
"""
