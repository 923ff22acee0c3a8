"""A URDF file as written: :func:`parse_urdf` reads it with :mod:`xml.etree` into :class:`UrdfModel`
(every link with its inertial, every joint with its origin, axis and limits), and the rotation and
inertia helpers it and :mod:`plant.robots.urdf` use (``rpy`` is fixed-axis roll-pitch-yaw,
``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``; units m, rad, kg, kg m^2, N m, rad/s, N m s/rad).
:mod:`plant.robots.urdf` reduces a model to the serial chain of a robot arm.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from smcspo.common.errors import PlantError

#: Joint types that move (one degree of freedom each). ``continuous`` is a
#: revolute joint without position limits.
MOVABLE_TYPES = ("revolute", "continuous", "prismatic")
#: The joint types of the arm itself (base to the last revolute joint).
REVOLUTE_TYPES = ("revolute", "continuous")
#: Every joint type :func:`serial_chain` accepts anywhere in the file.
KNOWN_TYPES = MOVABLE_TYPES + ("fixed",)


# --------------------------------------------------------------------------- #
# Rotation helpers (pure)
# --------------------------------------------------------------------------- #
def rpy_to_matrix(rpy) -> np.ndarray:
    """Rotation matrix of URDF roll-pitch-yaw (rad): ``Rz(y) @ Ry(p) @ Rx(r)``, shape (3, 3)."""
    r, p, y = (float(v) for v in rpy)
    cr, sr = math.cos(r), math.sin(r)
    cp, sp = math.cos(p), math.sin(p)
    cy, sy = math.cos(y), math.sin(y)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def matrix_to_rpy(R: np.ndarray) -> np.ndarray:
    """Inverse of :func:`rpy_to_matrix` (rad, shape (3,)); pitch in ``[-pi/2, pi/2]``."""
    R = np.asarray(R, dtype=float)
    sp = -R[2, 0]
    if abs(sp) < 1.0 - 1e-12:
        p = math.asin(sp)
        r = math.atan2(R[2, 1], R[2, 2])
        y = math.atan2(R[1, 0], R[0, 0])
    else:  # gimbal lock: put everything in yaw
        p = math.copysign(math.pi / 2, sp)
        r = 0.0
        y = math.atan2(-R[0, 1], R[1, 1])
    return np.array([r, p, y])


# --------------------------------------------------------------------------- #
# Inertia checks (pure)
# --------------------------------------------------------------------------- #
def inertia_matrix(ixx, iyy, izz, ixy=0.0, iyz=0.0, ixz=0.0) -> np.ndarray:
    """Symmetric 3x3 inertia tensor (kg m^2) from the six URDF entries."""
    return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]], dtype=float)


@dataclass(frozen=True)
class InertiaCheck:
    """Physical-consistency check of one inertia tensor about its centre of mass.

    Attributes
    ----------
    eigenvalues : ndarray, shape (3,)
        Principal moments, kg m^2, ascending.
    positive_definite : bool
        All principal moments > 0.
    triangle : bool
        Each principal moment <= the sum of the other two (a real mass
        distribution satisfies this; equality for a flat body).
    triangle_margin : float
        ``min_i (sum of the other two - I_i)``, kg m^2 (>= 0 when ``triangle``).
    """

    eigenvalues: np.ndarray
    positive_definite: bool
    triangle: bool
    triangle_margin: float

    @property
    def ok(self) -> bool:
        return self.positive_definite and self.triangle


def check_inertia(inertia: np.ndarray, rtol: float = 1e-9) -> InertiaCheck:
    """Check an inertia tensor (kg m^2, about the COM) for physical consistency.

    The triangle inequality is checked on the principal moments with a
    relative slack ``rtol * trace`` so that flat bodies (equality) pass.
    """
    inertia = np.asarray(inertia, dtype=float)
    if inertia.shape != (3, 3) or not np.allclose(inertia, inertia.T, rtol=0, atol=1e-15):
        raise PlantError(f"inertia must be a symmetric 3x3 matrix, got {inertia.tolist()}")
    ev = np.linalg.eigvalsh(inertia)
    total = float(ev.sum())
    margin = float(min(total - 2.0 * e for e in ev))
    return InertiaCheck(
        eigenvalues=ev,
        positive_definite=bool(ev[0] > 0.0),
        triangle=bool(margin >= -rtol * abs(total)),
        triangle_margin=margin,
    )


#: Relative margin by which :func:`physical_inertia` clears the triangle inequality.
TRIANGLE_SLACK = 1e-6


def physical_inertia(inertia: np.ndarray) -> tuple[np.ndarray, bool]:
    """``(tensor, changed)``: ``inertia`` (kg m^2, about the COM) made physically consistent.

    A tensor whose principal moments ``I1 <= I2 <= I3`` break the triangle
    inequality ``I1 + I2 >= I3`` is no rigid body's. PyBullet replaces such a
    tensor by zero (its "Bad inertia tensor properties" warning), which would
    make the PyBullet plant and the arm FMU disagree; instead both get the
    nearest consistent tensor with the same principal axes: ``I1`` and
    ``I2`` raised by half the deficit each (plus a relative
    ``TRIANGLE_SLACK``), ``I3`` unchanged. A consistent tensor is returned
    unchanged (``changed`` False).
    """
    inertia = np.asarray(inertia, dtype=float)
    if check_inertia(inertia).triangle:
        return inertia, False
    ev, vec = np.linalg.eigh(inertia)
    deficit = ev[2] * (1.0 + TRIANGLE_SLACK) - ev[0] - ev[1]
    ev = ev + np.array([0.5 * deficit, 0.5 * deficit, 0.0])
    out = vec @ np.diag(ev) @ vec.T
    return 0.5 * (out + out.T), True


# --------------------------------------------------------------------------- #
# The URDF as written
# --------------------------------------------------------------------------- #
@dataclass(frozen=True)
class UrdfInertial:
    """A link's ``<inertial>``: mass, kg; ``com_xyz``, m, and ``com_rpy``, rad, in
    the link frame; ``inertia`` (3, 3), kg m^2, about the COM in the frame
    rotated by ``com_rpy``."""

    mass: float
    com_xyz: np.ndarray
    com_rpy: np.ndarray
    inertia: np.ndarray

    def inertia_in_link_frame(self) -> np.ndarray:
        """The COM inertia rotated into the link frame, kg m^2, (3, 3)."""
        R = rpy_to_matrix(self.com_rpy)
        return R @ self.inertia @ R.T


@dataclass(frozen=True)
class UrdfLink:
    name: str
    inertial: UrdfInertial  # zero mass / zero inertia when the URDF has none


@dataclass(frozen=True)
class UrdfJoint:
    """One ``<joint>`` as written. Limits are ``inf``/``nan`` where absent
    (position limits ``-inf``/``inf`` for ``continuous``); ``damping``
    (N m s/rad) and ``friction`` (N m) are 0 where no ``<dynamics>``."""

    name: str
    type: str
    parent: str
    child: str
    origin_xyz: np.ndarray
    origin_rpy: np.ndarray
    axis: np.ndarray
    lower: float
    upper: float
    velocity_limit: float
    effort_limit: float
    damping: float
    friction: float

    @property
    def movable(self) -> bool:
        return self.type in MOVABLE_TYPES


@dataclass(frozen=True)
class UrdfModel:
    """Every link and joint of a URDF, in file order."""

    name: str
    path: Path
    links: tuple[UrdfLink, ...]
    joints: tuple[UrdfJoint, ...]

    def link(self, name: str) -> UrdfLink:
        for link in self.links:
            if link.name == name:
                return link
        raise PlantError(f"{self.path}: no link named {name!r}")

    @property
    def root_link(self) -> str:
        children = {j.child for j in self.joints}
        roots = [l.name for l in self.links if l.name not in children]
        if len(roots) != 1:
            raise PlantError(f"{self.path}: expected exactly one root link, found {roots}")
        return roots[0]


def _floats(text: str | None, n: int, default: float, where: str) -> np.ndarray:
    if text is None:
        return np.full(n, default, dtype=float)
    parts = text.split()
    if len(parts) != n:
        raise PlantError(f"{where}: expected {n} numbers, got {text!r}")
    try:
        return np.array([float(p) for p in parts])
    except ValueError:
        raise PlantError(f"{where}: not numbers: {text!r}") from None


def _attr_float(elem, key: str, default: float, where: str) -> float:
    text = elem.get(key) if elem is not None else None
    if text is None:
        return default
    try:
        return float(text)
    except ValueError:
        raise PlantError(f"{where}: attribute {key}={text!r} is not a number") from None


def parse_urdf(path: str | Path) -> UrdfModel:
    """Read a URDF file into a :class:`UrdfModel` (pure; raises :class:`PlantError`)."""
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except FileNotFoundError:
        raise PlantError(f"URDF file not found: {path}") from None
    except ET.ParseError as exc:
        raise PlantError(f"{path}: not valid XML: {exc}") from None
    if root.tag != "robot":
        raise PlantError(f"{path}: root element is <{root.tag}>, expected <robot>")

    links = []
    for le in root.findall("link"):
        name = le.get("name")
        where = f"{path}: link {name!r}"
        ie = le.find("inertial")
        if ie is None:
            inertial = UrdfInertial(0.0, np.zeros(3), np.zeros(3), np.zeros((3, 3)))
        else:
            oe = ie.find("origin")
            xyz = _floats(oe.get("xyz") if oe is not None else None, 3, 0.0, where + " inertial origin xyz")
            rpy = _floats(oe.get("rpy") if oe is not None else None, 3, 0.0, where + " inertial origin rpy")
            mass = _attr_float(ie.find("mass"), "value", 0.0, where + " mass")
            te = ie.find("inertia")
            vals = {k: _attr_float(te, k, 0.0, where + " inertia")
                    for k in ("ixx", "iyy", "izz", "ixy", "iyz", "ixz")}
            inertial = UrdfInertial(mass, xyz, rpy, inertia_matrix(**vals))
        links.append(UrdfLink(name, inertial))

    joints = []
    for je in root.findall("joint"):
        name = je.get("name")
        jtype = je.get("type")
        where = f"{path}: joint {name!r}"
        pe, ce = je.find("parent"), je.find("child")
        if pe is None or ce is None:
            raise PlantError(f"{where}: needs <parent> and <child>")
        oe = je.find("origin")
        xyz = _floats(oe.get("xyz") if oe is not None else None, 3, 0.0, where + " origin xyz")
        rpy = _floats(oe.get("rpy") if oe is not None else None, 3, 0.0, where + " origin rpy")
        ae = je.find("axis")
        axis = _floats(ae.get("xyz") if ae is not None else None, 3, 0.0, where + " axis")
        if ae is None:
            axis = np.array([1.0, 0.0, 0.0])  # URDF default
        if jtype in MOVABLE_TYPES:
            norm = float(np.linalg.norm(axis))
            if norm == 0.0:
                raise PlantError(f"{where}: axis is zero")
            axis = axis / norm
        lim = je.find("limit")
        if jtype == "continuous":
            lower, upper = -math.inf, math.inf
        else:
            lower = _attr_float(lim, "lower", 0.0, where + " limit")
            upper = _attr_float(lim, "upper", 0.0, where + " limit")
        dyn = je.find("dynamics")
        joints.append(UrdfJoint(
            name=name, type=jtype, parent=pe.get("link"), child=ce.get("link"),
            origin_xyz=xyz, origin_rpy=rpy, axis=axis,
            lower=lower, upper=upper,
            velocity_limit=_attr_float(lim, "velocity", math.inf, where + " limit"),
            effort_limit=_attr_float(lim, "effort", math.inf, where + " limit"),
            damping=_attr_float(dyn, "damping", 0.0, where + " dynamics"),
            friction=_attr_float(dyn, "friction", 0.0, where + " dynamics"),
        ))
    return UrdfModel(name=root.get("name", path.stem), path=path,
                     links=tuple(links), joints=tuple(joints))
