"""SMCSPO + extremum-seeking controller: the pure numerical core (numpy only).

Nothing in this package imports Zenoh, PyBullet, fmpy or Rerun.
"""
