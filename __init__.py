"""smcspo: co-simulation of SMCSPO (sliding mode control with a sliding perturbation observer)
whose gain ``lambda_d`` is tuned online by extremum seeking, on PyBullet, FMU and other plants,
over Eclipse Zenoh in lock-step, recorded with Rerun.

The one installed package. Its parts are subpackages (the repository's top-level folders):
:mod:`smcspo.controller` (the pure numerical core: observer, sliding law, ES, costs;
``smcspo.controller.AdaptiveController`` for closing the loop yourself), :mod:`smcspo.plant`,
:mod:`smcspo.fmu`, :mod:`smcspo.orchestrator` (runtime, recording, experiments, the command
line) and :mod:`smcspo.common` (exceptions, caches).

The Python API (``docs/api.md``), loaded on first use so that ``import smcspo.controller``
stays light::

    import smcspo
    run = smcspo.run("default", set={"time.duration": 1.0})
    run.summary["trajectory_sha256"], run.q.shape          # (500, 7), rad
    df = run.to_pandas()                                   # the columns of `smcspo export`

- :func:`run`, :func:`load_scenario`, :func:`read_recording`, :func:`sweep`, :class:`Run`,
  ``UNITS`` (see :mod:`smcspo.orchestrator.api`);
- the exceptions: :class:`SmcspoError` and its subclasses (:class:`ScenarioError`,
  :class:`RecordingError`, ...).
"""

from smcspo.common.errors import (EngineError, FmuError, ParameterError, ParticipantError,  # noqa: F401
                                  PlantError, ProtocolError, RecordingError, ScenarioError, SecurityError,
                                  SmcspoError, TransportError)
from smcspo.orchestrator import __version__  # noqa: F401

_API = ("run", "load_scenario", "read_recording", "sweep", "Run", "UNITS", "MODES")


def __getattr__(name: str):
    if name in _API:
        from smcspo.orchestrator import api

        return getattr(api, name)
    raise AttributeError(f"module 'smcspo' has no attribute {name!r}")


def __dir__():
    return sorted([*globals(), *_API])
