"""Plants behind one interface (:class:`plant.base.Plant`): PyBullet and MuJoCo arms and any co-simulation FMU.

- :mod:`plant.base`: the interface, ``reset(q0, qd0)`` and ``step(tau)``;
  :mod:`plant.arm_options`: the per-joint and payload options our plants share, checked alike.
- :mod:`plant.pybullet_plant`: PyBullet (the only module importing pybullet).
- :mod:`plant.mujoco_plant`: MuJoCo (the only module importing mujoco).
- :mod:`plant.fmi` (the fmpy chokepoint) and :mod:`plant.fmu_plant`: an FMI 2.0/3.0
  co-simulation FMU through a variable mapping.
- :mod:`plant.robots`: the robot registry and URDF parsing; :mod:`plant.identify`:
  decoupled ``J_j``, ``B_j`` through the plant interface.

May import: :mod:`common`, numpy, pybullet, mujoco, fmpy. Nothing of :mod:`controller`,
:mod:`fmu` or :mod:`orchestrator`.
"""
