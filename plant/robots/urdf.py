"""Pure URDF parsing: the kinematic chain and link inertials of a serial arm.

No PyBullet here: this module reads a URDF with :mod:`xml.etree` and returns
plain dataclasses of numpy arrays, so the PyBullet plant, the plant FMU's
parameter generator and the tests all read the *same* numbers from the same
file.

Frames and conventions (those of the URDF spec):

- A joint's ``origin`` (xyz, rpy) is the pose of the joint frame in the
  parent link's frame; the child link's frame *is* the joint frame (rotated
  by ``q`` about ``axis``, which is expressed in that joint frame).
- ``rpy`` is fixed-axis roll-pitch-yaw: ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``.
- A link's ``<inertial>`` gives the centre of mass (``origin xyz``) and the
  inertia tensor about the centre of mass, in a frame rotated by
  ``origin rpy`` from the link frame. :func:`serial_chain` rotates it into the
  link frame: ``I_link = R @ I @ R.T``.

Units: m, rad, kg, kg m^2, N m, rad/s, N m s/rad.

The parsing itself lives in :mod:`plant.robots.urdf_model` (re-exported here). The two entry points:

- :func:`parse_urdf` returns every link and joint as written
  (:class:`UrdfModel`).
- :func:`serial_chain` reduces it to the movable joints from base to tip
  (:class:`SerialChain`): fixed joints are folded in (a fixed joint's
  transform is composed into the next movable joint's origin, and the
  inertials of fixed-attached links are merged into the moving body they
  ride on), which is what a recursive rigid-body algorithm needs.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from smcspo.common.errors import PlantError

from smcspo.plant.robots.urdf_model import (  # noqa: F401 (re-exported: the parsed file and its helpers)
    KNOWN_TYPES, MOVABLE_TYPES, REVOLUTE_TYPES, TRIANGLE_SLACK, InertiaCheck, UrdfInertial, UrdfJoint, UrdfLink,
    UrdfModel, _attr_float, _floats, check_inertia, inertia_matrix, matrix_to_rpy, parse_urdf, physical_inertia,
    rpy_to_matrix)


# --------------------------------------------------------------------------- #
# The serial chain of movable joints
# --------------------------------------------------------------------------- #
@dataclass(frozen=True)
class SerialChain:
    """Movable joints of a serial arm from base to tip, with the bodies they move.

    Body ``i`` is the child link of movable joint ``i`` plus every link
    attached to it by fixed joints (merged); its frame is the child link's
    frame. Arrays are indexed by joint, ``n`` = number of movable joints.

    Attributes
    ----------
    name : str
        Robot name from the URDF.
    base_link : str
        The fixed base (root) link.
    joint_names, joint_types, link_names : tuple of str, length n
    origin_xyz : ndarray (n, 3)
        Position of joint frame ``i`` in body ``i-1``'s frame (body ``-1`` is
        the base link), m. Fixed joints in between are composed in.
    origin_rpy : ndarray (n, 3)
        Its orientation as URDF rpy, rad.
    origin_R : ndarray (n, 3, 3)
        The same orientation as a rotation matrix.
    axis : ndarray (n, 3)
        Unit joint axis in joint frame ``i``.
    mass : ndarray (n,)
        Body mass, kg.
    com : ndarray (n, 3)
        Body centre of mass in its frame, m.
    inertia : ndarray (n, 3, 3)
        Body inertia about its COM, in its frame, kg m^2.
    lower, upper, velocity_limit, effort_limit : ndarray (n,)
        Limits, rad, rad/s, N m.
    damping, friction : ndarray (n,)
        URDF ``<dynamics>``: viscous damping, N m s/rad; friction, N m.
    tip_xyz, tip_R : ndarray (3,), (3, 3)
        Pose of the last fixed-attached frame (e.g. a TCP) in the last body's
        frame; identity when there is none.
    locked_joints : tuple of str
        Prismatic joints beyond the last revolute joint, held at 0 and
        treated as fixed (their links are merged into the last body).
    repaired_inertias : tuple of str
        Links whose inertia tensor broke the triangle inequality and was
        replaced by the nearest consistent one (:func:`physical_inertia`).
    """

    name: str
    base_link: str
    joint_names: tuple[str, ...]
    joint_types: tuple[str, ...]
    link_names: tuple[str, ...]
    origin_xyz: np.ndarray
    origin_rpy: np.ndarray
    origin_R: np.ndarray
    axis: np.ndarray
    mass: np.ndarray
    com: np.ndarray
    inertia: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    velocity_limit: np.ndarray
    effort_limit: np.ndarray
    damping: np.ndarray
    friction: np.ndarray
    tip_xyz: np.ndarray
    tip_R: np.ndarray
    locked_joints: tuple[str, ...] = ()
    repaired_inertias: tuple[str, ...] = ()

    @property
    def n(self) -> int:
        return len(self.joint_names)


def _merge_inertial(acc: tuple[float, np.ndarray, np.ndarray],
                    mass: float, com: np.ndarray, inertia: np.ndarray):
    """Combine (mass, com, inertia about com) pairs expressed in one frame."""
    m0, c0, I0 = acc
    m = m0 + mass
    if m <= 0.0:
        return (0.0, np.zeros(3), np.zeros((3, 3)))
    c = (m0 * c0 + mass * com) / m

    def shift(mi, ci, Ii):
        d = ci - c
        return Ii + mi * (float(d @ d) * np.eye(3) - np.outer(d, d))

    return (m, c, shift(m0, c0, I0) + shift(mass, com, inertia))


def serial_chain(model: UrdfModel | str | Path) -> SerialChain:
    """Reduce a URDF to its serial chain of revolute joints (pure).

    The arm is the path of joints from the base to the deepest revolute
    (or continuous) joint. Prismatic joints beyond it (a gripper's fingers,
    Franka Panda's ``panda_finger_joint1/2``) are **locked** at position 0:
    treated as fixed, so the hand and fingers are one rigid body merged into
    the last link (:attr:`SerialChain.locked_joints`; the PyBullet plant
    loads a copy of the file with those joints made fixed, see
    :func:`normalized_urdf_text`, so both plants see the same body).

    Raises :class:`PlantError`, naming the joint or link, for: a joint type
    other than revolute, continuous, prismatic or fixed; a prismatic joint
    between the base and the last revolute joint; revolute joints on two
    branches of the tree, or a movable joint on a side branch off the arm
    (not a serial arm); a moving body of zero mass (a link moved by a joint,
    with the links fixed to it, must have a mass > 0).
    """
    if not isinstance(model, UrdfModel):
        model = parse_urdf(model)
    locked = locked_joints(model)
    if locked:
        model = UrdfModel(name=model.name, path=model.path, links=model.links,
                          joints=tuple(_as_fixed(j) if j.name in locked else j for j in model.joints))
    by_parent: dict[str, list[UrdfJoint]] = {}
    for j in model.joints:
        by_parent.setdefault(j.parent, []).append(j)
    base = model.root_link

    names, types, links = [], [], []
    o_xyz, o_R, o_rpy, axes = [], [], [], []
    bodies = []  # (mass, com, inertia) per movable joint
    lims = []
    repaired = []  # links whose inertia physical_inertia changed
    # Walk the tree; each frontier entry is (link, body it rides on (-1 = base),
    # pose of the link's frame in that body's frame).
    frontier = [(base, -1, np.zeros(3), np.eye(3))]
    while frontier:
        movable_below = [f for f in frontier if _has_movable_below(f[0], by_parent)]
        if len(movable_below) > 1:
            raise PlantError(f"{model.path}: the tree branches into several movable "
                             f"chains at {[f[0] for f in movable_below]}; only serial arms are supported")
        link_name, body, p, R = frontier.pop(0)
        # merge this link's inertial into the body it rides on (the base's is dropped)
        if body >= 0:
            ine = model.link(link_name).inertial
            fixed_inertia, changed = physical_inertia(ine.inertia)
            if changed:
                repaired.append(link_name)
                ine = UrdfInertial(ine.mass, ine.com_xyz, ine.com_rpy, fixed_inertia)
            com_b = p + R @ ine.com_xyz
            I_b = R @ ine.inertia_in_link_frame() @ R.T
            bodies[body] = _merge_inertial(bodies[body], ine.mass, com_b, I_b)
        for j in by_parent.get(link_name, []):
            pj = p + R @ j.origin_xyz
            Rj = R @ rpy_to_matrix(j.origin_rpy)
            if j.movable:  # after locking: revolute or continuous
                names.append(j.name)
                types.append(j.type)
                links.append(j.child)
                o_xyz.append(pj)
                o_R.append(Rj)
                # keep the rpy as written when no fixed joint was composed in
                # (matrix_to_rpy would pick another, equivalent triple at pitch = +-pi/2)
                composed = bool(np.any(p != 0.0) or np.any(R != np.eye(3)))
                o_rpy.append(matrix_to_rpy(Rj) if composed else j.origin_rpy.copy())
                axes.append(j.axis)
                lims.append((j.lower, j.upper, j.velocity_limit, j.effort_limit, j.damping, j.friction))
                bodies.append((0.0, np.zeros(3), np.zeros((3, 3))))
                frontier.append((j.child, len(bodies) - 1, np.zeros(3), np.eye(3)))
            else:
                frontier.append((j.child, body, pj, Rj))
    if not names:
        raise PlantError(f"{model.path}: no movable joints")
    tip_p, tip_R = _tip_frame(links[-1], by_parent)
    for i, (mass, _, _) in enumerate(bodies):
        if not mass > 0.0:
            raise PlantError(
                f"{model.path}: link {links[i]!r} (moved by joint {names[i]!r}) has zero mass, with the links "
                "fixed to it; every moving body needs a mass > 0 and an inertia (give the link an <inertial> "
                "with its mass, or merge it into its neighbour)")
    lims_a = np.array(lims, dtype=float).reshape(-1, 6)
    o_R_a = np.array(o_R)
    return SerialChain(
        name=model.name, base_link=base,
        joint_names=tuple(names), joint_types=tuple(types), link_names=tuple(links),
        origin_xyz=np.array(o_xyz), origin_rpy=np.array(o_rpy),
        origin_R=o_R_a, axis=np.array(axes),
        mass=np.array([b[0] for b in bodies]), com=np.array([b[1] for b in bodies]),
        inertia=np.array([b[2] for b in bodies]),
        lower=lims_a[:, 0].copy(), upper=lims_a[:, 1].copy(),
        velocity_limit=lims_a[:, 2].copy(), effort_limit=lims_a[:, 3].copy(),
        damping=lims_a[:, 4].copy(), friction=lims_a[:, 5].copy(),
        tip_xyz=tip_p, tip_R=tip_R, locked_joints=tuple(sorted(locked)),
        repaired_inertias=tuple(repaired),
    )


def _tip_frame(last: str, by_parent: dict[str, list[UrdfJoint]]) -> tuple[np.ndarray, np.ndarray]:
    """The tip: the last fixed frame hanging off the last body ``last`` (first leaf found), as its
    position and rotation in that body's frame."""
    tip_p, tip_R = np.zeros(3), np.eye(3)
    p, R = np.zeros(3), np.eye(3)
    while by_parent.get(last):
        j = by_parent[last][0]
        if j.movable:
            break
        p = p + R @ j.origin_xyz
        R = R @ rpy_to_matrix(j.origin_rpy)
        last = j.child
        tip_p, tip_R = p, R
    return tip_p, tip_R


def _has_movable_below(link: str, by_parent: dict[str, list[UrdfJoint]]) -> bool:
    for j in by_parent.get(link, []):
        if j.movable or _has_movable_below(j.child, by_parent):
            return True
    return False


def _as_fixed(j: UrdfJoint) -> UrdfJoint:
    """``j`` as a fixed joint at position 0 (same origin, parent and child)."""
    return UrdfJoint(name=j.name, type="fixed", parent=j.parent, child=j.child,
                     origin_xyz=j.origin_xyz, origin_rpy=j.origin_rpy, axis=j.axis,
                     lower=0.0, upper=0.0, velocity_limit=math.inf, effort_limit=math.inf,
                     damping=0.0, friction=0.0)


def locked_joints(model: UrdfModel) -> frozenset[str]:
    """The prismatic joints :func:`serial_chain` locks (those beyond the last revolute joint).

    Checks the tree first and raises :class:`PlantError` naming the joint
    for every case :func:`serial_chain` refuses (see there).
    """
    parent_of: dict[str, UrdfJoint] = {}
    for j in model.joints:
        if j.type not in KNOWN_TYPES:
            raise PlantError(f"{model.path}: joint {j.name!r} has type {j.type!r}; a serial arm takes "
                             f"{', '.join(REVOLUTE_TYPES)} joints (and fixed; prismatic only beyond the "
                             "last revolute joint, where it is locked)")
        if j.child in parent_of:
            raise PlantError(f"{model.path}: link {j.child!r} is the child of two joints "
                             f"({parent_of[j.child].name!r}, {j.name!r}); a URDF must be a tree")
        parent_of[j.child] = j
    model.root_link  # exactly one root (raises otherwise)

    def path(j: UrdfJoint) -> list[UrdfJoint]:  # joints from the base to j, j last
        out, seen = [j], {j.name}
        while j.parent in parent_of:
            j = parent_of[j.parent]
            if j.name in seen:
                raise PlantError(f"{model.path}: joint {j.name!r} is in a loop; a URDF must be a tree")
            seen.add(j.name)
            out.append(j)
        return out[::-1]

    revolute = [j for j in model.joints if j.type in REVOLUTE_TYPES]
    if not revolute:
        raise PlantError(f"{model.path}: no movable joints (no revolute or continuous joint); "
                         "a serial arm needs at least one")
    paths = {j.name: path(j) for j in revolute}
    last = max(revolute, key=lambda j: len(paths[j.name]))
    arm = paths[last.name]
    arm_names = {j.name for j in arm}
    for j in revolute:
        if j.name not in arm_names:
            fork = next(a.parent for a, b in zip(arm, paths[j.name]) if a.name != b.name)
            raise PlantError(f"{model.path}: not a serial arm: revolute joints {j.name!r} and {last.name!r} "
                             f"are on different branches of the tree (they part at link {fork!r}); "
                             "only serial arms are supported")
    for j in arm:
        if j.type not in REVOLUTE_TYPES + ("fixed",):
            raise PlantError(f"{model.path}: joint {j.name!r} is {j.type}, between the base and the last "
                             f"revolute joint {last.name!r}; the arm may have revolute and continuous joints "
                             "only (and fixed ones)")
    locked = set()
    for j in model.joints:
        if j.type != "prismatic":
            continue
        if last in path(j):
            locked.add(j.name)
        else:
            raise PlantError(f"{model.path}: not a serial arm: prismatic joint {j.name!r} branches off the arm "
                             f"at link {j.parent!r}, before its last revolute joint {last.name!r}; only movable "
                             "joints beyond the last revolute joint (a gripper) are supported, and they are locked")
    return frozenset(locked)


def normalized_urdf_text(path: str | Path, locked: frozenset[str] | tuple[str, ...] = ()) -> str:
    """The URDF at ``path`` as the PyBullet plant loads it for a user's arm.

    Four changes, none of which alters the model :func:`serial_chain` reads:

    - every joint in ``locked`` becomes ``type="fixed"`` (its limit and dynamics removed);
    - an inertia tensor that breaks the triangle inequality is replaced by
      :func:`physical_inertia`'s, as :func:`serial_chain` does (PyBullet
      would set it to zero);
    - a link without ``<inertial>`` gets an explicit zero one (the URDF spec's
      default; PyBullet would otherwise give it 1 kg and a unit inertia);
    - relative and ``package://`` mesh file names become absolute (found
      relative to the file's directory), since the copy lives elsewhere.
    """
    import os

    src = Path(path)
    try:
        tree = ET.parse(src)
    except (OSError, ET.ParseError) as exc:
        raise PlantError(f"cannot read URDF {src}: {exc}") from None
    root = tree.getroot()
    for el in root.iter():
        fn = el.get("filename")
        if not fn or el.tag != "mesh":
            continue
        rel = fn[len("package://"):] if fn.startswith("package://") else fn
        if "://" in rel or os.path.isabs(rel):
            continue
        parts = Path(rel).parts  # package://<name>/x: x beside the file, or <name>/x
        for cand in (src.parent / rel, *([src.parent.joinpath(*parts[1:])] if len(parts) > 1 else [])):
            if cand.is_file():
                el.set("filename", str(cand.resolve()))
                break
    for je in root.findall("joint"):
        if je.get("name") in locked:
            je.set("type", "fixed")
            for tag in ("limit", "dynamics", "axis", "mimic", "safety_controller", "calibration"):
                for sub in je.findall(tag):
                    je.remove(sub)
    for le in root.findall("link"):
        te = le.find("inertial/inertia")
        if te is not None:
            vals = {k: _attr_float(te, k, 0.0, f"{src}: link {le.get('name')!r} inertia")
                    for k in ("ixx", "iyy", "izz", "ixy", "iyz", "ixz")}
            fixed, changed = physical_inertia(inertia_matrix(**vals))
            if changed:
                for k, (a, b) in {"ixx": (0, 0), "iyy": (1, 1), "izz": (2, 2), "ixy": (0, 1),
                                  "iyz": (1, 2), "ixz": (0, 2)}.items():
                    te.set(k, repr(float(fixed[a, b])))
        if le.find("inertial") is None:
            ine = ET.SubElement(le, "inertial")
            ET.SubElement(ine, "origin", xyz="0 0 0", rpy="0 0 0")
            ET.SubElement(ine, "mass", value="0")
            ET.SubElement(ine, "inertia", ixx="0", ixy="0", ixz="0", iyy="0", iyz="0", izz="0")
    return ET.tostring(root, encoding="unicode")
