"""The 3D robot in a recording: the URDF loaded and its joint transforms per step, the camera that
frames the arm, and the blueprint.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from smcspo.common.errors import RecordingError
from smcspo.orchestrator.recording.schema import (CYCLES_PATH, ES_STYLE, EXACT_FIELDS, EXACT_PATH, JOINT_COLORS,
                                                  Q_COLOR, Q_REF_COLOR, ROBOT_JOINTS_PATH, ROBOT_PATH,
                                                  ROBOT_TF_STATIC_PATH, VIEW_FIELDS, VIEW_PATH, _rerun)


# --------------------------------------------------------------------------- #
# 3D robot: joint transforms from joint angles (pure numpy)
# --------------------------------------------------------------------------- #
def _quat_from_rpy(rpy: Sequence[float]) -> np.ndarray:
    """Quaternion (x, y, z, w) of URDF fixed-axis roll-pitch-yaw, ``R = Rz Ry Rx``."""
    r, p, y = (0.5 * float(a) for a in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy,
                     cr * cp * sy - sr * sp * cy,
                     cr * cp * cy + sr * sp * sy])


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` of quaternions (x, y, z, w); ``b`` may be (m, 4)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz], axis=-1)


@dataclass(frozen=True)
class _RobotJoint:
    index: int            # column in the joint arrays
    joint_type: str       # revolute | continuous | prismatic
    parent_frame: str
    child_frame: str
    origin_xyz: np.ndarray
    origin_quat: np.ndarray
    axis: np.ndarray

    def transforms(self, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Translations (m, 3) and quaternions (m, 4) of parent->child at joint values (m,).

        The URDF joint transform: origin (xyz, rpy), then the joint motion about
        (revolute) or along (prismatic) ``axis`` expressed in the joint frame.
        """
        m = values.shape[0]
        if self.joint_type == "prismatic":
            quat = np.broadcast_to(self.origin_quat, (m, 4)).copy()
            rot = _quat_to_matrix(self.origin_quat)
            trans = self.origin_xyz[None, :] + values[:, None] * (rot @ self.axis)[None, :]
            return trans, quat
        half = 0.5 * values
        q_axis = np.concatenate([np.sin(half)[:, None] * self.axis[None, :], np.cos(half)[:, None]], axis=1)
        return np.broadcast_to(self.origin_xyz, (m, 3)).copy(), _quat_mul(self.origin_quat, q_axis)


def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


# --------------------------------------------------------------------------- #
# Blueprint
# --------------------------------------------------------------------------- #
def robot_view_eye(tree) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Default camera of the 3D robot view: ``(eye position, look target)``, m, in the URDF root frame.

    The robot's link frames at zero joint angles (forward kinematics of the
    URDF joint origins, fixed joints included) span a box; the camera looks at
    its centre from the front-right, above, from 1.7 x the robot's size (the
    distance from the base to the farthest link frame, at least 0.5 m): with
    the viewer's ~55 degree field of view the arm stays in the picture in any
    pose within its joint limits (tests/test_recording.py checks this). ``tree`` is a ``rerun.urdf.UrdfTree``.
    """
    children: dict[str, list] = {}
    for j in tree.joints():
        children.setdefault(j.parent_link, []).append(j)
    points = [np.zeros(3)]
    stack = [(tree.root_link().name, np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]))]
    seen: set[str] = set()
    while stack:
        link, pos, quat = stack.pop()
        if link in seen:  # a malformed URDF with a loop: do not spin
            continue
        seen.add(link)
        for j in children.get(link, ()):
            child_pos = pos + _quat_to_matrix(quat) @ np.asarray(j.origin_xyz, dtype=float)
            child_quat = _quat_mul(quat, _quat_from_rpy(j.origin_rpy))
            points.append(child_pos)
            stack.append((j.child_link, child_pos, child_quat))
    pts = np.array(points)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    target = 0.5 * (lo + hi)
    size = max(float(np.max(np.linalg.norm(pts, axis=1))), 0.5)
    direction = np.array([1.0, -1.2, 0.5])
    eye = target + 1.7 * size * direction / np.linalg.norm(direction)
    return tuple(float(v) for v in eye), tuple(float(v) for v in target)


def build_blueprint(joint_names: Sequence[str], *, robot_name: str | None = None,
                    robot_eye: tuple[Sequence[float], Sequence[float]] | None = None, cost_unit: str = "s rad^2",
                    cycles: bool = False):
    """The default viewer layout of a recording.

    Left: the 3D robot (when a URDF was given, in half the column: its visual geometry, not the
    collision geometry, URDF primitives solid; camera at ``robot_eye = (position, look target)``, m,
    see :func:`robot_view_eye`, if given), then tabs of per-joint ES panels (up to 4 per page):
    ``lambda_d`` and ``lambda_hat`` of one joint in one panel (1/s), and the ES cost ``J`` of one
    joint in ``cost_unit`` (recording.schema.cost_unit_label: ``s rad^2`` for the default cost).
    Middle: ``q`` vs ``q_ref`` per joint (tabs of up to 4 per page).
    Right: tracking errors and torques. The time panel starts on ``sim_time``.
    With ``cycles`` (a periodic task) the ES tabs open on one point per cycle: the cycle cost and
    ``lambda_d`` (``/cycles``).
    """
    rr = _rerun()
    import rerun.blueprint as rrb

    left = []
    if robot_name is not None:
        eye = None
        if robot_eye is not None:
            eye = rrb.EyeControls3D(kind=rrb.Eye3DKind.Orbital, position=robot_eye[0], look_target=robot_eye[1],
                                    eye_up=(0.0, 0.0, 1.0))
        left.append(rrb.Spatial3DView(
            name=f"robot ({robot_name})", origin="/",
            contents=[f"+ {ROBOT_PATH}/**", f"- {ROBOT_PATH}/{robot_name}/collision_geometries/**"],
            # URDF primitives (Indy-7's cylinders) are drawn as wireframes unless told otherwise.
            defaults=[rr.Cylinders3D.from_fields(fill_mode="solid"), rr.Boxes3D.from_fields(fill_mode="solid"),
                      rr.Ellipsoids3D.from_fields(fill_mode="solid")],
            eye_controls=eye))
    def paged(views: list, what: str) -> list:
        return [rrb.Vertical(*views[i:i + 4], name=f"{what} {i + 1}-{min(i + 4, len(views))}")
                for i in range(0, len(views), 4)]

    n = len(joint_names)
    exact_width, view_width = len(EXACT_FIELDS) * n + 1, len(VIEW_FIELDS) * n
    exact_at = {f: i for i, f in enumerate(EXACT_FIELDS)}
    view_at = {f: i for i, (f, _) in enumerate(VIEW_FIELDS)}

    def series(exact: dict[str, list[int]] | None = None, view: dict[str, list[int]] | None = None, **kw):
        """A time series panel of the given signals and joints (``{field: [joint index, ...]}``) of
        :data:`EXACT_PATH` and :data:`VIEW_PATH`: each entity holds every joint's signals, the panel
        shows only these (``visible_series``)."""
        contents, overrides = [], {}
        for path, width, at, wanted in ((EXACT_PATH, exact_width, exact_at, exact),
                                        (VIEW_PATH, view_width, view_at, view)):
            if not wanted:
                continue
            visible = [False] * width
            for field, joints in wanted.items():
                for j in joints:
                    visible[at[field] * n + j] = True
            contents.append(path)
            overrides[path] = rr.SeriesLines.from_fields(visible_series=visible)
        return rrb.TimeSeriesView(contents=contents, overrides=overrides, **kw)

    every = list(range(n))
    gains = [series({"lambda_d": [j]}, {"lambda_hat": [j]}, name=f"{name}: lambda_d, lambda_hat (1/s)")
             for j, name in enumerate(joint_names)]
    costs = [series(view={"cost": [j]}, name=f"{name}: ES cost J ({cost_unit})")
             for j, name in enumerate(joint_names)]
    per_cycle = [rrb.Vertical(
        rrb.TimeSeriesView(name=f"cycle cost: mean ES cost J per cycle ({cost_unit})",
                           contents=[f"{CYCLES_PATH}/cost"]),
        rrb.TimeSeriesView(name="cycle gain lambda_d (1/s)", contents=[f"{CYCLES_PATH}/lambda_d"]),
        name="per cycle")] if cycles else []
    left.append(rrb.Tabs(*per_cycle, *paged(gains, "lambda joints"), *paged(costs, "cost joints")))
    joints = [series(view={"q": [j], "q_ref": [j]}, name=f"{name}: q vs q_ref (deg)")
              for j, name in enumerate(joint_names)]
    pages = paged(joints, "joints")
    right = [series(view={"error": every}, name="tracking error e = q - q_ref (deg)"),
             series({"tau": every}, name="torque tau sent (N m)"),
             series({"tau_cmd": every}, name="torque tau_cmd unclipped (N m)")]
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Vertical(*left, row_shares=[1, 1] if robot_name is not None else None),
                       rrb.Tabs(*pages), rrb.Vertical(*right), column_shares=[1, 1, 1]),
        rrb.TimePanel(timeline="sim_time"),
        collapse_panels=True,
    )


def load_robot(urdf_path: Path, joint_names: Sequence[str]):
    """The URDF's tree (Rerun's ``UrdfTree``) and a :class:`_RobotJoint` per joint of ``joint_names``
    (the plant's URDF joint names, in the run's joint order)."""
    rr = _rerun()
    if not urdf_path.is_file():
        raise RecordingError(f"URDF {urdf_path} does not exist; pass the robot's urdf_path or None")
    try:
        tree = rr.urdf.UrdfTree.from_file_path(urdf_path, ROBOT_PATH.lstrip("/"),
                                               static_transform_entity_path=ROBOT_TF_STATIC_PATH)
    except Exception as exc:  # noqa: BLE001
        raise RecordingError(f"Rerun cannot load URDF {urdf_path}: {exc}") from exc
    by_name = {j.name: j for j in tree.joints()}
    joints = []
    for idx, name in enumerate(joint_names):
        j = by_name.get(name)
        if j is None:
            raise RecordingError(
                f"joint {name!r} is not in URDF {urdf_path} (its joints: {sorted(by_name)}); "
                "joint_names must be the plant's URDF joint names")
        if j.joint_type not in ("revolute", "continuous", "prismatic"):
            raise RecordingError(f"joint {name!r} of URDF {urdf_path} is {j.joint_type}, not a movable joint")
        axis = np.asarray(j.axis, dtype=float)
        norm = float(np.linalg.norm(axis))
        joints.append(_RobotJoint(
            index=idx, joint_type=j.joint_type, parent_frame=j.parent_link, child_frame=j.child_link,
            origin_xyz=np.asarray(j.origin_xyz, dtype=float), origin_quat=_quat_from_rpy(j.origin_rpy),
            axis=axis / norm if norm > 0 else np.array([0.0, 0.0, 1.0])))
    return tree, tuple(joints)


def send_robot_transforms(rr, rec, robot_joints: Sequence[_RobotJoint], k: np.ndarray, t_ns: np.ndarray,
                          qs: np.ndarray) -> None:
    """Send the joint transforms of the 3D robot for steps ``k`` (``qs``: their q, ``(m, n)`` rad)."""
    nj = len(robot_joints)
    trans = np.empty((len(k), nj, 3))
    quats = np.empty((len(k), nj, 4))
    for c, joint in enumerate(robot_joints):
        trans[:, c], quats[:, c] = joint.transforms(qs[:, joint.index])
    rec.send_columns(
        ROBOT_JOINTS_PATH,
        indexes=[rr.TimeColumn("step", sequence=np.repeat(k, nj)),
                 rr.TimeColumn("sim_time", duration=np.repeat(t_ns, nj).astype("timedelta64[ns]"))],
        columns=rr.Transform3D.columns(
            translation=trans.reshape(-1, 3), quaternion=quats.reshape(-1, 4),
            parent_frame=[j.parent_frame for j in robot_joints] * len(k),
            child_frame=[j.child_frame for j in robot_joints] * len(k)))


def series_lines(rr, joint_names: Sequence[str]):
    """The names, colours and widths of the plotted series: of :data:`EXACT_PATH` (and ``t``) and of
    the viewer's copies :data:`VIEW_PATH`; two ``SeriesLines``."""
    names, colors, widths = [], [], []
    for field in EXACT_FIELDS:
        for j, joint in enumerate(joint_names):
            names.append(f"{joint} {field}")
            colors.append(Q_COLOR if field == "q" else Q_REF_COLOR if field == "q_ref" else
                          ES_STYLE["lambda_d"][0] if field == "lambda_d" else JOINT_COLORS[j % len(JOINT_COLORS)])
            widths.append(ES_STYLE["lambda_d"][1] if field == "lambda_d" else 1.5)
    exact = rr.SeriesLines(names=names + ["t"], colors=colors + [(0, 0, 0)], widths=widths + [1.0])
    names, colors, widths = [], [], []
    for field, unit in VIEW_FIELDS:
        for j, joint in enumerate(joint_names):
            names.append(f"{joint} {field} ({unit if unit != 'cost unit' else 'cost'})")
            colors.append(Q_COLOR if field == "q" else Q_REF_COLOR if field == "q_ref" else
                          ES_STYLE[field][0] if field in ES_STYLE else JOINT_COLORS[j % len(JOINT_COLORS)])
            widths.append(ES_STYLE[field][1] if field in ES_STYLE else 2.0 if field == "q" else 1.5)
    return exact, rr.SeriesLines(names=names, colors=colors, widths=widths)
