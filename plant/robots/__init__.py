"""The robot registry: which arms the plants know, and where their URDFs are.

``get_robot(name)`` returns a :class:`RobotInfo` with the URDF path, the
movable joints in plant order (base to tip), their limits as the URDF gives
them, the URDF's joint damping, and two poses: ``q_home`` (all joints zero)
and ``q_initial`` (the default initial pose of a run and of identification).

Known robots:

- ``"kuka_iiwa"``: KUKA LBR iiwa 7-DOF, ``pybullet_data/kuka_iiwa/model.urdf``
  (shipped with PyBullet). Its URDF gives every joint
  ``<dynamics damping="0.5"/>`` (N m s/rad).
- ``"indy7"``: Neuromeka Indy-7 6-DOF, ``plant/robots/indy7.urdf``, written
  for this project from the published parameters (see ``README.md`` here).

Any other serial revolute arm: ``get_robot("path/to/arm.urdf")`` (or
``"pybullet_data:franka_panda/panda.urdf"`` for a file shipped with
PyBullet) reads the URDF and derives what the registry states by hand for
the two above (the rules are in ``README.md`` here, "Your own arm").

Everything here is pure (no PyBullet); the limits and the kinematic chain are
parsed with :mod:`plant.robots.urdf`. The one side effect is
:meth:`RobotInfo.pybullet_urdf`, which writes a URDF arm's normalised copy
into the build cache.
"""

from __future__ import annotations

import hashlib
import math
import os
import re
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from smcspo.common.buildcache import build_root, file_lock
from smcspo.common.errors import PlantError
from smcspo.plant.base import JointSpec
from smcspo.plant.robots.urdf import SerialChain, normalized_urdf_text, serial_chain

_HERE = Path(__file__).resolve().parent


def _pybullet_data_path() -> Path:
    try:
        import pybullet_data  # small, no physics
    except ImportError as exc:  # pragma: no cover - pybullet is a dependency
        raise PlantError("pybullet_data is not importable; install pybullet (pip install pybullet)") from exc
    return Path(pybullet_data.getDataPath()).resolve()


@dataclass(frozen=True)
class RobotInfo:
    """A robot arm the plants can load.

    Attributes
    ----------
    name : str
        Registry name (``"kuka_iiwa"``, ``"indy7"``).
    urdf_path : pathlib.Path
        Absolute path of the URDF.
    description : str
        One line for humans.
    joint_names : tuple of str, length n
        Movable joints, base to tip (the plant's joint order).
    lower, upper : ndarray (n,)
        Position limits, rad.
    velocity_limit : ndarray (n,)
        Speed limits, rad/s (declared; PyBullet does not enforce them).
    effort_limit : ndarray (n,)
        Torque limits, N m (the plants clip to these).
    joint_damping : ndarray (n,)
        Viscous joint damping from the URDF's ``<dynamics damping>``, N m s/rad
        (0 where absent).
    q_home : ndarray (n,)
        All joints zero, rad.
    q_initial : ndarray (n,)
        Default initial pose of a run and of identification, rad.
    q_goal : ndarray (n,)
        Goal of the default move from ``q_initial`` (a suggestion for
        scenarios; the closed-loop probe and ``smcspo identify --move-to
        default`` use it), rad.
    armature : ndarray (n,)
        Reflected rotor inertia of the geared arm, ``n_gear^2 J_rotor``, kg m^2 per
        joint: the geared model scenarios select with ``[plant] armature = "robot"``.
        Not published for either arm; stated assumptions of the order that Franka
        publishes for its FR3 (0.61, 0.61, 0.46, 0.46, 0.21, 0.21, 0.21 kg m^2), a
        7-DOF arm of the same class with harmonic drives (README.md here).
    viscous : ndarray (n,)
        Viscous joint friction of the geared model, N m s/rad (``[plant] viscous = "robot"``).
    urdf_sha256 : str
        SHA-256 (hex) of the URDF file's bytes: what recordings and the run's
        scenario hash name, so a changed file is noticed.
    key : str
        A short identifier usable in file names and C identifiers: the
        registry name, or ``<urdf robot name>_<first 10 hex of urdf_sha256>``
        for a URDF arm (the arm FMU's model identifier is ``<key>_arm``).
    """

    name: str
    urdf_path: Path
    description: str
    joint_names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    velocity_limit: np.ndarray
    effort_limit: np.ndarray
    joint_damping: np.ndarray
    q_home: np.ndarray
    q_initial: np.ndarray
    q_goal: np.ndarray
    armature: np.ndarray = None
    viscous: np.ndarray = None
    urdf_sha256: str = ""
    key: str = ""
    _chain: SerialChain = field(repr=False, compare=False, default=None)

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def from_urdf(self) -> bool:
        """True for an arm given by its URDF path (not a registry name)."""
        return self.name not in _REGISTRY

    def pybullet_urdf(self) -> Path:
        """The file the PyBullet plant loads.

        A registry robot's own URDF. A URDF arm's normalised copy
        (:func:`plant.robots.urdf.normalized_urdf_text`: locked joints made
        fixed, explicit zero inertials, absolute mesh paths), written once to
        ``<build>/robots/<key>/pybullet-v<NORMALIZED_VERSION>.urdf``.
        """
        if not self.from_urdf:
            return self.urdf_path
        out = robot_cache_dir(self) / f"pybullet-v{NORMALIZED_VERSION}.urdf"
        if not out.is_file():
            text = normalized_urdf_text(self.urdf_path, self._chain.locked_joints)
            with file_lock(out.with_suffix(".lock")):
                if not out.is_file():
                    tmp = out.with_suffix(f".tmp{os.getpid()}")
                    tmp.write_text(text)
                    os.replace(tmp, out)
        return out

    def chain(self) -> SerialChain:
        """The URDF's serial chain (joint origins, axes, link inertials); see :mod:`plant.robots.urdf`."""
        return self._chain

    def joint_specs(self) -> tuple[JointSpec, ...]:
        """The joints as :class:`plant.base.JointSpec` (rad, rad/s, N m), base to tip."""
        return tuple(
            JointSpec(name=n, lower=float(lo), upper=float(hi),
                      velocity_limit=float(v), effort_limit=float(e))
            for n, lo, hi, v, e in zip(self.joint_names, self.lower, self.upper,
                                       self.velocity_limit, self.effort_limit)
        )


def _deg(*values: float) -> np.ndarray:
    return np.radians(np.array(values, dtype=float))


# name -> (description, URDF path resolver, q_initial in rad, q_goal in rad,
#          geared model: armature kg m^2, viscous friction N m s/rad)
_REGISTRY = {
    "kuka_iiwa": (
        "KUKA LBR iiwa 7-DOF (pybullet_data/kuka_iiwa/model.urdf)",
        lambda: _pybullet_data_path() / "kuka_iiwa" / "model.urdf",
        # elbow bent, shoulder (joint 2) loaded by gravity, wrist clear of its limits
        _deg(0.0, 30.0, 0.0, -60.0, 0.0, 45.0, 0.0),
        # every joint +30 deg (well inside the limits)
        _deg(30.0, 60.0, 30.0, -30.0, 30.0, 75.0, 30.0),
        # shoulder and elbow drives larger than the wrist's, rounded up from the FR3's
        np.array([1.0, 1.0, 0.5, 0.5, 0.2, 0.2, 0.2]),
        # the URDF's own <dynamics damping="0.5"/> on every joint
        np.full(7, 0.5),
    ),
    "indy7": (
        "Neuromeka Indy-7 6-DOF (plant/robots/indy7.urdf, project's own model)",
        lambda: _HERE / "indy7.urdf",
        # the paper's experiment starts here (Section IV) and moves to q_home
        _deg(45.0, -45.0, -45.0, 0.0, 90.0, 0.0),
        # ... and the paper's goal is home
        np.zeros(6),
        # shoulder/elbow (joints 1-3) carry the 6-DOF arm's largest drives; without them the
        # rigid model's joint 2-3 inertia ratio (~4.8) makes the decoupled loop diverge
        np.array([2.0, 2.0, 1.0, 0.5, 0.5, 0.5]),
        # no published value: the KUKA URDF's 0.5 N m s/rad, the same class of drive
        np.full(6, 0.5),
    ),
}

#: Names :func:`get_robot` accepts.
KNOWN_ROBOTS: tuple[str, ...] = tuple(_REGISTRY)


def get_robot(name: str | os.PathLike) -> RobotInfo:
    """Look up a robot by registry name, or read a URDF arm from its path.

    ``name`` is a registry name (:data:`KNOWN_ROBOTS`) or a URDF (see
    :func:`is_urdf_spec`, :func:`resolve_urdf`; a relative path is taken from
    the working directory). A URDF arm's :attr:`RobotInfo.name` is its
    absolute path, so ``get_robot(info.name)`` finds it again.

    Raises
    ------
    PlantError
        If ``name`` is not a known robot (the message lists them), its URDF
        cannot be read, or the URDF is not a serial revolute arm.
    """
    if is_urdf_spec(name):
        path = resolve_urdf(name)
        return _urdf_robot(str(path), hashlib.sha256(path.read_bytes()).hexdigest())
    return _registry_robot(str(name))


@lru_cache(maxsize=None)
def _registry_robot(name: str) -> RobotInfo:
    if name not in _REGISTRY:
        raise PlantError(f"unknown robot {name!r}; known robots: {', '.join(KNOWN_ROBOTS)} "
                         "(or the path of a URDF file, ending in .urdf)")
    description, path_fn, q_initial, q_goal, armature, viscous = _REGISTRY[name]
    path = Path(path_fn()).resolve()
    if not path.is_file():
        raise PlantError(f"robot {name!r}: URDF not found at {path}")
    sha = hashlib.sha256(path.read_bytes()).hexdigest()
    chain = serial_chain(path)
    if len(q_initial) != chain.n:
        raise PlantError(f"robot {name!r}: q_initial has {len(q_initial)} values, URDF has {chain.n} joints")
    return _robot_info(chain, name=name, path=path, description=description, sha=sha, key=name,
                       q_initial=q_initial, q_goal=q_goal, armature=armature, viscous=viscous)


def _robot_info(chain, *, name: str, path: Path, description: str, sha: str, key: str,
                q_initial: np.ndarray, q_goal: np.ndarray, armature: np.ndarray, viscous: np.ndarray) -> RobotInfo:
    """The :class:`RobotInfo` of ``chain`` (a registry robot or a URDF arm), every array read-only."""
    for arr in (chain.lower, chain.upper, chain.velocity_limit, chain.effort_limit,
                chain.damping, q_initial, q_goal, armature, viscous):
        arr.setflags(write=False)
    q_home = np.zeros(chain.n)
    q_home.setflags(write=False)
    return RobotInfo(
        name=name, urdf_path=path, description=description,
        joint_names=chain.joint_names,
        lower=chain.lower, upper=chain.upper,
        velocity_limit=chain.velocity_limit, effort_limit=chain.effort_limit,
        joint_damping=chain.damping,
        q_home=q_home, q_initial=q_initial, q_goal=q_goal,
        armature=armature, viscous=viscous, urdf_sha256=sha, key=key, _chain=chain,
    )


# --------------------------------------------------------------------------- #
# Any serial revolute arm from its URDF
# --------------------------------------------------------------------------- #
#: Prefix of a URDF shipped with PyBullet: ``pybullet_data:franka_panda/panda.urdf``.
PYBULLET_DATA_PREFIX = "pybullet_data:"
#: Bump when plant.robots.urdf.normalized_urdf_text changes, so cached copies are rewritten.
NORMALIZED_VERSION = 1

#: The default move of a URDF arm: ``q_goal = q_initial + min(GOAL_FRACTION * range, GOAL_MAX)``.
GOAL_FRACTION = 0.1
GOAL_MAX = math.radians(30.0)
#: Range assumed for a joint without position limits (continuous), rad.
UNLIMITED_RANGE = 2.0 * math.pi
#: Diagonal dominance of the geared model: off-diagonal row sum <= DOMINANCE x diagonal.
DOMINANCE = 0.5
#: Armature floor, as a fraction of the largest rigid diagonal inertia along the move.
ARMATURE_FLOOR = 0.1
#: Poses on the default move at which the armature rule is checked.
ARMATURE_POSES = 11


def is_urdf_spec(name) -> bool:
    """True when ``name`` names a URDF file (ends in ``.urdf`` or has the ``pybullet_data:`` prefix)."""
    text = os.fspath(name) if isinstance(name, os.PathLike) else name
    return isinstance(text, str) and (text.lower().endswith(".urdf") or text.startswith(PYBULLET_DATA_PREFIX))


def resolve_urdf(spec: str | os.PathLike, base: str | Path | None = None) -> Path:
    """The absolute path of a URDF spec: ``pybullet_data:REL`` (PyBullet's data directory),
    an absolute path, or a path relative to ``base`` (default: the working directory).

    Raises PlantError if the file does not exist.
    """
    text = os.fspath(spec)
    if text.startswith(PYBULLET_DATA_PREFIX):
        path = _pybullet_data_path() / text[len(PYBULLET_DATA_PREFIX):]
    else:
        path = Path(text).expanduser()
        if not path.is_absolute():
            path = Path(base or Path.cwd()) / path
    path = path.resolve()
    if not path.is_file():
        raise PlantError(f"URDF {text!r} not found (looked at {path}); give the path of an existing .urdf file")
    return path


def robot_cache_dir(info: RobotInfo) -> Path:
    """``<build>/robots/<key>/``: the normalised URDF and the identification of a URDF arm."""
    d = build_root() / "robots" / info.key
    d.mkdir(parents=True, exist_ok=True)
    return d


def default_poses(lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(q_initial, q_goal)`` of a URDF arm from its limits (rad).

    ``q_initial`` is the middle of each joint's range (0 for a joint without
    limits); ``q_goal = q_initial + min(0.1 range, 30 deg)`` (range ``2 pi``
    without limits). The goal stays at least 40 % of the range inside the
    upper limit.
    """
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    finite = np.isfinite(lower) & np.isfinite(upper)
    q_initial = np.where(finite, 0.5 * (np.where(finite, lower, 0) + np.where(finite, upper, 0)), 0.0)
    span = np.where(finite, np.where(finite, upper, 0) - np.where(finite, lower, 0), UNLIMITED_RANGE)
    return q_initial, q_initial + np.minimum(GOAL_FRACTION * span, GOAL_MAX)


def geared_armature(chain: SerialChain, q_initial, q_goal) -> np.ndarray:
    """The armature (kg m^2 per joint) of a URDF arm's geared model.

    With ``M(q)`` the rigid mass matrix (:func:`plant.robots.rigid.mass_matrix`)
    at ``ARMATURE_POSES`` poses from ``q_initial`` to ``q_goal``,
    ``A_j = max(max_q(sum_{i != j} |M_ji(q)| / DOMINANCE - M_jj(q)),
    ARMATURE_FLOOR * max_q max_i M_ii(q))``: the geared mass matrix
    ``M + diag(A)`` is diagonally dominant (each off-diagonal row sum at most
    half the diagonal) on the whole move, so by Gershgorin the eigenvalues of
    ``diag(M + A)^-1 (M + A)`` lie in [0.5, 1.5] and the modal inertia ratios
    of ``(M + A)^-1 diag(J)`` with ``J`` the identified diagonal are in
    [0.67, 2], inside the 0.27 .. 3.7 in which the decoupled SMCSPO loop is
    stable. The floor stands for the rotor of a small drive (the wrist
    joints' own inertia is 1e-3 .. 1e-2 kg m^2).
    """
    from smcspo.plant.robots.rigid import mass_matrix

    q_initial, q_goal = np.asarray(q_initial, float), np.asarray(q_goal, float)
    need = np.zeros(chain.n)
    diag_max = 0.0
    for s in np.linspace(0.0, 1.0, ARMATURE_POSES):
        M = mass_matrix(chain, q_initial + (q_goal - q_initial) * s)
        d = np.diag(M)
        off = np.abs(M).sum(axis=1) - np.abs(d)
        need = np.maximum(need, off / DOMINANCE - d)
        diag_max = max(diag_max, float(d.max()))
    return np.maximum(need, ARMATURE_FLOOR * diag_max)


def _key(name: str, sha: str) -> str:
    slug = re.sub(r"[^A-Za-z0-9_]", "_", name).strip("_") or "urdf"
    if not slug[0].isalpha():
        slug = "u" + slug
    return f"{slug[:40]}_{sha[:10]}"


@lru_cache(maxsize=None)
def _urdf_robot(path_text: str, sha: str) -> RobotInfo:
    """A URDF arm (path absolute, ``sha`` its content hash: a changed file is read again)."""
    path = Path(path_text)
    chain = serial_chain(path)
    for i, name in enumerate(chain.joint_names):
        e = chain.effort_limit[i]
        if not (math.isfinite(e) and e > 0):
            raise PlantError(f"{path}: joint {name!r} has no effort limit (<limit effort=...> in N m); "
                             "the plants clip torques to it and the controller saturates at it")
    q_initial, q_goal = default_poses(chain.lower, chain.upper)
    armature = geared_armature(chain, q_initial, q_goal)
    return _robot_info(chain, name=str(path), path=path,
                       description=f"{chain.name} {chain.n}-DOF from {path.name} (sha256 {sha[:12]})",
                       sha=sha, key=_key(chain.name, sha), q_initial=q_initial, q_goal=q_goal,
                       armature=armature, viscous=chain.damping.copy())
