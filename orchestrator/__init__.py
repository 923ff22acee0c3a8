"""Everything that runs, records and studies the controller on a plant.

Sub-packages, from the bottom up (each may import only those below it, and
:mod:`fmu`, :mod:`plant`, :mod:`controller`, :mod:`common`):

- :mod:`orchestrator.runtime`: scenarios, the wire protocol, the transports
  (in-process and Zenoh), the lock-step orchestrator and the participants;
- :mod:`orchestrator.recording`: Rerun recordings, replay, reports;
- :mod:`orchestrator.experiments` (the paper's study, tuning) and
  :mod:`orchestrator.bench` (benchmarks);
- :mod:`orchestrator.commands`: the ``smcspo`` command line;
- :mod:`orchestrator.api`: the Python API (``smcspo.run``, ``smcspo.read_recording``, ...).
"""

__version__ = "0.1.0"
