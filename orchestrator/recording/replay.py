"""Replaying recordings: in the viewer, through a plant, through a fresh controller.

- :func:`open_viewer` spawns the Rerun viewer on a recording (:func:`open_rrd` on any ``.rrd``).
- :func:`replay_plant` re-drives a plant open loop with the recorded torques
  from the recorded initial state and measures, per joint, how far its
  trajectory drifts from the recorded one: the way to compare plant models
  (PyBullet vs the arm FMU) on the same input. On another plant than the
  recorded one it diverges by design (:func:`other_plant_note`); what the run
  would have done there is a closed-loop re-run (:mod:`.rerun_run`).
- :func:`replay_controller` feeds the recorded samples to a fresh
  :class:`controller.adaptive.AdaptiveController` built from the recorded
  scenario and checks it reproduces the recorded torques and ``lambda_d``
  (a regression check of the controller).

Recordings are read with :func:`orchestrator.recording.read_recording`.
Units: rad, rad/s, N m; divergences are also given in degrees where the name
says so.
"""

from __future__ import annotations

import dataclasses
import math
import os
import subprocess
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from smcspo.common.errors import RecordingError, ScenarioError, SmcspoError
from smcspo.orchestrator.recording import RecordedRun
from smcspo.orchestrator.recording.live import (check_port, die_with_parent, free_port, has_display,
                                                 rerun_executable, stop_process, web_viewer_url)
from smcspo.orchestrator.recording.schema import FLOAT32_FIELDS

_DEG = 180.0 / math.pi


# --------------------------------------------------------------------------- #
# Viewer
# --------------------------------------------------------------------------- #

def open_viewer(path: str | os.PathLike[str], *, web: bool = False, bind: str = "127.0.0.1",
                web_port: int = 9090) -> int:
    """Open ``path`` in the Rerun viewer and wait for it to close; return its exit code.

    The file is read first (so a foreign schema or Rerun version gets a clear
    :class:`RecordingError`). ``web=True`` serves the web viewer instead
    (``rerun --web-viewer FILE``), which needs no display: on ``bind`` (default
    127.0.0.1, this machine only) and HTTP port ``web_port``; the URL is printed, and
    the viewer process (its own process group) is stopped when this call returns,
    also on Ctrl-C or an error.

    Raises
    ------
    RecordingError
        Unreadable recording, or no display for the native viewer.
    """
    from smcspo.orchestrator.recording import read_recording

    run = read_recording(path)
    if not web and not has_display():
        raise RecordingError(
            f"no display: $DISPLAY and $WAYLAND_DISPLAY are unset, so the Rerun viewer cannot open a window "
            f"here. Open {run.path} on a machine with a display (`rerun {run.path}`), or serve the web "
            f"viewer from here with `smcspo replay {run.path} --web`")
    return open_rrd(run.path, web=web, bind=bind, web_port=web_port)


def open_rrd(path: str | os.PathLike[str], *, web: bool = False, bind: str = "127.0.0.1",
             web_port: int = 9090) -> int:
    """Open any ``.rrd`` file in the Rerun viewer (``web``: serve the web viewer on ``bind``, HTTP
    port ``web_port``, print its URL); wait for it and return its exit code. The viewer (for the
    web viewer, its process group) is stopped when this returns, also on Ctrl-C or an error.

    Raises
    ------
    RecordingError
        No display for the native viewer, or the viewer cannot be started.
    """
    cmd = rerun_executable()
    grpc_port = None
    if web:
        check_port(int(web_port), "--web-port")
        grpc_port = free_port("127.0.0.1" if bind in ("0.0.0.0", "::", "localhost") else bind)
        cmd += ["--web-viewer", "--bind", bind, "--port", str(grpc_port),
                "--web-viewer-port", str(int(web_port)), str(path)]
    else:
        if not has_display():
            raise RecordingError(f"no display: $DISPLAY and $WAYLAND_DISPLAY are unset, so the Rerun viewer "
                                 f"cannot open a window here for {path}; serve the web viewer instead (--web)")
        cmd += [str(path)]
    try:
        proc = subprocess.Popen(cmd, start_new_session=web, preexec_fn=die_with_parent if web else None)
    except OSError as exc:
        raise RecordingError(f"cannot start the Rerun viewer ({' '.join(cmd)}): {exc}") from exc
    if web:
        print(f"Rerun web viewer for {path}: open {web_viewer_url(bind, int(web_port), grpc_port)} "
              f"(listening on {bind}; Ctrl-C stops it)", file=sys.stderr, flush=True)
    try:
        return proc.wait()
    finally:
        stop_process(proc)


# --------------------------------------------------------------------------- #
# Plant replay (open loop)
# --------------------------------------------------------------------------- #
@dataclass(frozen=True)
class PlantDivergence:
    """How far a re-driven plant drifts from the recorded trajectory, per joint.

    Attributes
    ----------
    plant : str
        ``"pybullet"`` or ``"fmu"``.
    robot : str
        Registry name of the robot replayed.
    joint_names : tuple of str
    steps : int
        Samples compared (the recorded ones after ``k = 0``).
    torque : str
        Which recorded torque drove the plant (``"tau"`` or ``"tau_applied"``).
    max_abs_q_deg, rms_q_deg, final_q_deg : ndarray (n,)
        ``q_replay - q_recorded``: max |.|, RMS, last value, degrees.
    max_abs_qd_deg_s : ndarray (n,)
        max |qd_replay - qd_recorded|, deg/s.
    q_replay, qd_replay : ndarray (N, n)
        The replayed trajectory, rad, rad/s (row 0 is the initial state).
    """

    plant: str
    robot: str
    joint_names: tuple[str, ...]
    steps: int
    torque: str
    max_abs_q_deg: np.ndarray
    rms_q_deg: np.ndarray
    final_q_deg: np.ndarray
    max_abs_qd_deg_s: np.ndarray
    q_replay: np.ndarray = dataclasses.field(repr=False)
    qd_replay: np.ndarray = dataclasses.field(repr=False)

    @property
    def max_abs_q_deg_all(self) -> float:
        return float(np.max(self.max_abs_q_deg)) if self.max_abs_q_deg.size else 0.0

    def to_dict(self) -> dict[str, Any]:
        return {
            "plant": self.plant, "robot": self.robot, "steps": self.steps, "torque": self.torque,
            "max_abs_q_deg": self.max_abs_q_deg_all,
            "joints": [{"name": name, "max_abs_q_deg": float(self.max_abs_q_deg[j]),
                        "rms_q_deg": float(self.rms_q_deg[j]), "final_q_deg": float(self.final_q_deg[j]),
                        "max_abs_qd_deg_s": float(self.max_abs_qd_deg_s[j])}
                       for j, name in enumerate(self.joint_names)],
        }


def check_recorded_urdf(run: RecordedRun) -> None:
    """For a run of a URDF arm (``metadata["robot_urdf_sha256"]``): its URDF must still be there, unchanged.

    Raises RecordingError naming the file and both hashes otherwise (a changed
    arm would replay another robot).
    """
    sha = run.metadata.get("robot_urdf_sha256")
    if not sha:
        return
    import hashlib

    from smcspo.common.errors import PlantError
    from smcspo.plant.robots import resolve_urdf

    named = str(run.metadata.get("robot", ""))
    try:
        path = resolve_urdf(named)
    except PlantError:
        raise RecordingError(f"{run.path}: the recorded robot's URDF {named} is missing on this machine; "
                             f"restore it (sha256 {sha}) to replay or re-run this recording") from None
    now = hashlib.sha256(path.read_bytes()).hexdigest()
    if now != sha:
        raise RecordingError(f"{run.path}: the recorded robot's URDF {path} has changed since the run "
                             f"(recorded sha256 {sha}, now {now}); restore the recorded file to replay or "
                             "re-run this recording")


def robot_of(run: RecordedRun) -> str:
    """The robot of a recording: ``metadata["robot"]`` (a registry name, or a URDF arm's path,
    checked by :func:`check_recorded_urdf`), else the registry robot whose joints match."""
    from smcspo.plant.robots import KNOWN_ROBOTS, get_robot

    named = run.metadata.get("robot")
    if isinstance(named, str) and named:
        check_recorded_urdf(run)
        return named
    for name in KNOWN_ROBOTS:
        if tuple(get_robot(name).joint_names) == tuple(run.joint_names):
            return name
    raise RecordingError(f"{run.path}: no known robot has joints {list(run.joint_names)} and the recording "
                         "has no metadata 'robot'; known robots: " + ", ".join(KNOWN_ROBOTS))


def make_plant(kind: str, robot: str, dt: float, run: RecordedRun | None = None):
    """A fresh plant of ``kind`` (``"pybullet"`` | ``"fmu"`` | ``"mujoco"``) for ``robot``.

    When ``run`` is given and its scenario re-parses (:func:`recorded_scenario`)
    with the same robot, the plant gets the recorded scenario's physics
    options (gravity, damping, FMU friction...); otherwise the plant's defaults.
    """
    if kind not in ("pybullet", "fmu", "mujoco"):
        raise RecordingError(f"unknown plant {kind!r}; use pybullet, fmu or mujoco")
    if run is not None:
        try:
            scn = recorded_scenario(run)
        except (SmcspoError, ImportError):
            scn = None
        if scn is not None and scn.robot == robot and math.isclose(scn.dt, dt):
            if scn.plant_kind != kind:
                # the other plant with the same arm: [plant] armature and viscous are in both
                # plants' options; a [plant.fmu] path of the recorded run is not this plant
                fmu = {k: v for k, v in scn.fmu_options.items() if k in ("armature", "viscous")} \
                    if kind == "fmu" else scn.fmu_options
                scn = dataclasses.replace(scn, plant_kind=kind, fmu_options=fmu)
            return scn.build_plant()
    if kind == "pybullet":
        from smcspo.plant.pybullet_plant import PyBulletPlant

        return PyBulletPlant(robot=robot, dt=dt)
    if kind == "mujoco":
        from smcspo.plant.mujoco_plant import MuJoCoPlant

        return MuJoCoPlant(robot, dt=dt)
    from smcspo.fmu.arm_plant import arm_fmu_plant

    return arm_fmu_plant(robot, dt=dt)


def _actuation_delay(run: RecordedRun) -> int:
    if "actuation_delay_steps" in run.metadata:
        return int(run.metadata["actuation_delay_steps"] or 0)
    try:
        return int(recorded_scenario(run).actuation_delay_steps)
    except (SmcspoError, ImportError):
        return 0


def replay_plant(run: RecordedRun, plant, *, plant_name: str = "", robot: str = "",
                 torque: str = "tau") -> PlantDivergence:
    """Drive ``plant`` open loop with the recorded torques and compare trajectories.

    The plant is reset to the recorded sample ``k = 0`` (``q``, ``qd``); over
    ``[t_i, t_{i+1}]`` it gets the recorded ``tau_i`` (``torque="tau"``, the
    controller's torque, shifted by one step when the run's metadata says
    ``actuation_delay_steps = 1``) or the torque the recorded plant reported
    applying over that step (``torque="tau_applied"``, row ``i + 1``).

    Parameters
    ----------
    run : RecordedRun
    plant : plant.base.Plant
        Fresh plant with ``run.n_joints`` joints and ``dt == run.dt``.
    torque : {"tau", "tau_applied"}
    """
    if torque not in ("tau", "tau_applied"):
        raise RecordingError(f"torque must be 'tau' or 'tau_applied', got {torque!r}")
    if plant.n_joints != run.n_joints:
        raise RecordingError(f"plant has {plant.n_joints} joints, recording {run.path} has {run.n_joints}")
    if not math.isclose(float(plant.dt), run.dt, rel_tol=1e-12):
        raise RecordingError(f"plant dt {plant.dt} s differs from the recording's dt {run.dt} s")
    if run.n_steps < 2:
        raise RecordingError(f"{run.path} has {run.n_steps} step(s); replaying needs at least 2")
    N, n = run.n_steps, run.n_joints
    if torque == "tau":
        tau_in = run.tau.copy()
        if _actuation_delay(run) == 1:
            tau_in = np.vstack([np.zeros((1, n)), tau_in[:-1]])
        inputs = tau_in[:-1]
    else:
        inputs = run.tau_applied[1:]
    q = np.empty((N, n))
    qd = np.empty((N, n))
    sample = plant.reset(run.q[0].copy(), run.qd[0].copy())
    q[0], qd[0] = sample.q, sample.qd
    for i in range(N - 1):
        sample = plant.step(np.ascontiguousarray(inputs[i]))
        q[i + 1], qd[i + 1] = sample.q, sample.qd
    dq = (q[1:] - run.q[1:]) * _DEG
    dqd = (qd[1:] - run.qd[1:]) * _DEG
    return PlantDivergence(
        plant=plant_name or type(plant).__name__, robot=robot, joint_names=run.joint_names, steps=N - 1,
        torque=torque, max_abs_q_deg=np.max(np.abs(dq), axis=0), rms_q_deg=np.sqrt(np.mean(dq ** 2, axis=0)),
        final_q_deg=dq[-1], max_abs_qd_deg_s=np.max(np.abs(dqd), axis=0), q_replay=q, qd_replay=qd)


# --------------------------------------------------------------------------- #
# Controller replay
# --------------------------------------------------------------------------- #
#: Controller outputs compared with the recording: ControlOutput field -> RecordedRun signal.
COMPARED_OUTPUTS: tuple[str, ...] = ("tau", "tau_cmd", "lambda_d", "lambda_hat", "cost", "cost_hp",
                                     "xhat1", "xhat2", "xhat3", "psi_hat", "s_hat")


@dataclass(frozen=True)
class ControllerReplay:
    """A fresh controller fed the recorded samples, compared with the recorded outputs.

    Attributes
    ----------
    steps : int
    max_abs_diff : dict of str -> ndarray (n,)
        Per output of :data:`COMPARED_OUTPUTS`: max over steps of
        ``|replayed - recorded|`` per joint (units of that output).
    first_mismatch : dict of str -> int or None
        Per output: first step ``k`` where it differs by more than ``atol``.
    atol : float
        Tolerance used for ``first_mismatch`` / :attr:`ok` (0: bit-exact).
    """

    joint_names: tuple[str, ...]
    steps: int
    max_abs_diff: dict[str, np.ndarray]
    first_mismatch: dict[str, int | None]
    atol: float

    @property
    def ok(self) -> bool:
        """``tau`` and ``lambda_d`` reproduced within ``atol`` at every step."""
        return self.first_mismatch["tau"] is None and self.first_mismatch["lambda_d"] is None

    def to_dict(self) -> dict[str, Any]:
        return {"steps": self.steps, "atol": self.atol, "ok": self.ok,
                "outputs": {name: {"max_abs_diff": float(np.max(d)) if d.size else 0.0,
                                   "max_abs_diff_per_joint": [float(x) for x in d],
                                   "first_mismatch_k": self.first_mismatch[name]}
                            for name, d in self.max_abs_diff.items()}}


def recorded_scenario(run: RecordedRun):
    """The :class:`orchestrator.runtime.scenario.Scenario` a recording was made from, re-parsed.

    The recorded scenario text, with the recorded command-line overrides
    (``metadata["overrides"]``) applied, parsed by the runtime's
    :func:`orchestrator.runtime.scenario.parse_scenario` relative to the recorded
    scenario file's folder. Raises :class:`ScenarioError` when that fails, and
    :class:`RecordingError` when the run's URDF arm is missing or changed
    (:func:`check_recorded_urdf`).
    """
    import copy

    from smcspo.orchestrator.runtime import scenario as scenario_mod

    where = f"{run.path} (recorded scenario {run.scenario_name!r})"
    check_recorded_urdf(run)
    if not run.scenario_text.strip():
        raise ScenarioError(f"{where}: the recording holds no scenario text")
    try:
        raw = tomllib.loads(run.scenario_text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{where}: the recorded scenario is not valid TOML: {exc}") from exc
    raw = copy.deepcopy(raw)
    overrides = tuple(run.metadata.get("overrides") or ())
    for o in overrides:
        scenario_mod.apply_override(raw, o, where)
    if run.scenario_name and isinstance(raw.get("scenario", {}), dict):
        # a scenario without [scenario] name is named after its file, which is not `where`
        raw.setdefault("scenario", {}).setdefault("name", run.scenario_name)
    source = run.metadata.get("scenario_source")
    base = Path(source).parent if isinstance(source, str) and source and not source.startswith("<") else None
    return scenario_mod.parse_scenario(raw, where, run.scenario_text, overrides, base=base)


def controller_config_of(run: RecordedRun):
    """The :class:`controller.adaptive.ControllerConfig` of a recorded run.

    In order: the resolved controller table the orchestrator stored in
    ``metadata["controller"]`` (exact, independent of files that may have
    changed since); else the re-parsed scenario (:func:`recorded_scenario`);
    ``dt`` and the joint count from the recording.
    """
    from smcspo.controller.adaptive import ControllerConfig

    table = run.metadata.get("controller")
    if isinstance(table, dict):
        return ControllerConfig.from_mapping(table, dt=run.dt, n_joints=run.n_joints)
    return recorded_scenario(run).controller_config()


def replay_controller(run: RecordedRun, controller=None, *, atol: float = 0.0) -> ControllerReplay:
    """Feed the recorded samples to a fresh controller and compare its outputs.

    At every recorded step ``k`` the controller gets the recorded
    ``(k, t, q, qd, q_ref, qd_ref, qdd_ref)``; its outputs are compared with
    the recorded ones (:data:`COMPARED_OUTPUTS`): those the recording holds as
    float32 (``recording.schema.FLOAT32_FIELDS``) after rounding the replayed
    value to float32, the others (tau, tau_cmd, lambda_d) as float64.

    Parameters
    ----------
    run : RecordedRun
        Must start at ``k = 0`` (the controller starts from its reset state).
    controller : optional
        Object with ``step(k, t, q, qd, q_ref, qd_ref, qdd_ref)``; default a
        fresh ``AdaptiveController`` built from the recorded scenario.
    atol : float
        Tolerance of the check (default 0: bit-exact).
    """
    if run.n_steps == 0:
        raise RecordingError(f"{run.path} has no steps to replay")
    if int(run.k[0]) != 0:
        raise RecordingError(f"{run.path} starts at step {int(run.k[0])}, not 0: the controller state at "
                             "that step is unknown")
    if controller is None:
        from smcspo.controller.adaptive import AdaptiveController

        try:
            controller = AdaptiveController(controller_config_of(run))
        except SmcspoError:
            raise
        except (TypeError, ValueError) as exc:
            raise ScenarioError(f"{run.path}: cannot build the controller from the recorded scenario: {exc}") from exc
    N, n = run.n_steps, run.n_joints
    got = {name: np.empty((N, n)) for name in COMPARED_OUTPUTS}
    s = run.signals
    for i in range(N):
        out = controller.step(int(run.k[i]), float(s["t"][i]), s["q"][i].copy(), s["qd"][i].copy(),
                              s["q_ref"][i].copy(), s["qd_ref"][i].copy(), s["qdd_ref"][i].copy())
        for name in COMPARED_OUTPUTS:
            got[name][i] = getattr(out, name)
    max_abs: dict[str, np.ndarray] = {}
    first: dict[str, int | None] = {}
    for name in COMPARED_OUTPUTS:
        if name in FLOAT32_FIELDS:  # recorded as float32: compared at that precision, bit for bit
            got[name] = got[name].astype(np.float32).astype(np.float64)
        diff = np.abs(got[name] - s[name])
        # NaN == NaN counts as reproduced; NaN vs a number as a mismatch.
        both_nan = np.isnan(got[name]) & np.isnan(s[name])
        diff = np.where(both_nan, 0.0, np.where(np.isnan(diff), np.inf, diff))
        max_abs[name] = diff.max(axis=0)
        bad = np.flatnonzero(np.any(diff > atol, axis=1))
        first[name] = int(run.k[bad[0]]) if bad.size else None
    return ControllerReplay(joint_names=run.joint_names, steps=N, max_abs_diff=max_abs, first_mismatch=first,
                            atol=atol)


def other_plant_note(run: RecordedRun, plant: str) -> str | None:
    """What an open-loop re-drive of ``run`` on ``plant`` means, when ``plant`` is not the recorded plant."""
    recorded = run.metadata.get("plant")
    if not isinstance(recorded, str) or not recorded or recorded == plant:
        return None
    return (f"note: {run.path} was recorded on {recorded}; re-driving {plant} open loop with its torques "
            f"diverges by design (no controller corrects the other model's errors, so they grow with time): it "
            f"compares plant models on the same input, it does not say what the run would have done on {plant}. "
            f"For that, re-run it closed loop: smcspo rerun {run.path} --plant {plant}")


def format_plant_divergence(res: PlantDivergence) -> str:
    lines = [f"open-loop replay on {res.plant} ({res.robot}), {res.steps} steps, input {res.torque}:",
             f"  {'joint':<22} {'max|dq| deg':>12} {'rms dq deg':>11} {'final dq deg':>13} {'max|dqd| deg/s':>15}"]
    for j, name in enumerate(res.joint_names):
        lines.append(f"  {name:<22} {res.max_abs_q_deg[j]:12.4g} {res.rms_q_deg[j]:11.4g} "
                     f"{res.final_q_deg[j]:13.4g} {res.max_abs_qd_deg_s[j]:15.4g}")
    return "\n".join(lines)


def format_controller_replay(res: ControllerReplay) -> str:
    tol = "bit-exact; the float32 outputs at float32" if res.atol == 0 else f"atol {res.atol:g}"
    lines = [f"controller replay, {res.steps} steps ({tol}): {'reproduced' if res.ok else 'MISMATCH'}",
             f"  {'output':<11} {'max |diff|':>12}  first mismatch k"]
    for name, d in res.max_abs_diff.items():
        fm = res.first_mismatch[name]
        lines.append(f"  {name:<11} {float(np.max(d)) if d.size else 0.0:12.3g}  {'-' if fm is None else fm}")
    return "\n".join(lines)
