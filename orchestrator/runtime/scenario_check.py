"""The one checker of a scenario value against its key's type and rule (:func:`check`).

The rule of each key is data in :data:`orchestrator.runtime.scenario_keys.KEYS` (bounds, whole
numbers, non-empty, a pattern, the allowed words of ``enum:``, the words a refusal says); the
joint count of a per-joint value is the robot's, given by the caller. :func:`check` returns the
value normalized (a float, an int, a tuple of floats per joint, ...) or raises a
:class:`~common.errors.ScenarioError` reading ``WHERE: table.key: reason``, the form the
flag blaming (:func:`orchestrator.runtime.scenario_tables._blame_flag`) relies on.

Two wordings of a number's refusal: a physics option of ``[plant]`` and its sub-tables states its
whole rule in one sentence, with its unit (``must be a finite number >= 0 (kg), got -1``, ``must be
a finite number >= 0 or 7 of them (one per joint, N m), got [1, 2]``): it is checked on the copy in
each plant's options, whichever key set it. The other tables say which part failed (``must be a
finite number, got 'x'``, ``must be > 0, got -1``, ``must be 7 finite numbers (one per joint)``).
The rules between keys stay with the table parsers (:mod:`orchestrator.runtime.scenario`).

A ``[controller]`` key that is a field of :class:`controller.config.ControllerConfig` is the
controller's: its rule is in :data:`controller.config.RULES` and :func:`check` hands its value to
:func:`controller.config.check_field`, the check ``ControllerConfig`` makes, so the refusal is the one
the run gives (``WHERE: [controller]: KEY must be ...``).
"""

from __future__ import annotations

import difflib
import math
import re

from smcspo.common.errors import ParameterError, ScenarioError
from smcspo.controller.config import RULES as CONTROLLER_RULES
from smcspo.controller.config import bounds_text, check_field, keeps
from smcspo.orchestrator.runtime.scenario_keys import KEYS, Key


def check(where: str, key: str, value, n: int | None = None, *, name: str | None = None):
    """``value`` of the dotted ``key`` checked against its type and rule in :data:`KEYS` and
    returned normalized; ``n`` is the joint count of a per-joint type; ``name`` the key an error
    names (default ``key``: a [plant] key copied into a plant's options is named as given)."""
    table, _, field = key.partition(".")
    if table == "controller" and field in CONTROLLER_RULES:
        try:
            return check_field(field, value, n or 1)
        except ParameterError as exc:
            raise ScenarioError(f"{where}: [controller]: {exc}") from exc
    k = KEYS[key]
    reason = _REASONS.get(k.type.split(":")[0], _no_rule)(k, key, value, n)
    if reason is not None:
        raise ScenarioError(f"{where}: {name or key}: {reason}")
    return _normal(k, value, n)


def choice_reason(value, choices, says: str = "") -> str | None:
    """Why ``value`` is not one of ``choices`` (words: with a close-match suggestion), or None;
    ``says`` in parentheses after the choices."""
    paren = f" ({says})" if says else ""
    if all(isinstance(c, int) for c in choices):
        if isinstance(value, bool) or value not in choices:
            return f"must be {' or '.join(map(str, choices))}{paren}, got {value!r}"
        return None
    if value in choices:
        return None
    hint = difflib.get_close_matches(str(value), [str(c) for c in choices], n=1)
    return (f"must be one of {list(choices)}{paren}, got {value!r}"
            + (f"; did you mean {hint[0]!r}?" if hint else ""))


def _finite(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _keeps(k: Key, x) -> bool:
    """A finite number ``x`` keeps the bounds (and wholeness) of ``k``."""
    return keeps(k, x) and (not k.whole or x == int(x))


def _bounds(k: Key) -> str:
    """The bounds of ``k`` in words: ``> 0``, ``>= 1``, ``in 1..1024`` (integers), ``in [0, 1)``,
    ``""``: none."""
    if k.type == "integer" and k.ge is not None and k.le is not None:
        return f"in {k.ge}..{k.le}"
    return bounds_text(k)


def _option(key: str) -> bool:
    """A physics option of ``[plant]`` or its sub-tables: its refusal states the whole rule, with its unit."""
    return key.startswith("plant.")


def _paren(k: Key, with_unit: bool, lead: str = "") -> str:
    """`` (says)`` of a refusal: ``says``, else (``with_unit``) the key's unit; ``lead`` first."""
    words = k.says or (k.unit if with_unit and k.unit not in ("", "-") else "")
    inner = ", ".join(w for w in (lead, words) if w)
    return f" ({inner})" if inner else ""


def _number(k: Key, key: str, v, n):
    if _finite(v) and _keeps(k, v):
        return None
    rule, option = _bounds(k), _option(key)
    if option or not _finite(v):
        return f"must be a finite number{' ' + rule if option and rule else ''}{_paren(k, option)}"
    return f"must be {rule}{_paren(k, False)}"


def _integer(k: Key, key: str, v, n):
    if isinstance(v, int) and not isinstance(v, bool) and _keeps(k, v):
        return None
    rule = _bounds(k)
    return f"must be an integer{' ' + rule if rule else ''}{_paren(k, False)}"


def _per_joint(k: Key, key: str, v, n):
    if k.type == "arm" and v == "robot":
        return None
    values = v if isinstance(v, list) else [v]
    fits = bool(values) and (not isinstance(v, list) or len(v) == n) and all(_finite(x) for x in values)
    if fits and all(_keeps(k, x) for x in values):
        return None
    rule, number = _bounds(k), "whole number" if k.whole else "finite number"
    if _option(key):
        return f"must be a {number}{' ' + rule if rule else ''} or {n} of them{_paren(k, True, 'one per joint')}"
    if not fits:
        return f"must be {n} finite numbers (one per joint)"
    return f"must be {number + 's ' if k.whole else ''}{rule}{_paren(k, False)}"


def _joint_damping(k: Key, key: str, v, n):
    if v in ("none", "urdf"):
        return None
    if isinstance(v, str):
        return f'must be "none", "urdf", a finite number {_bounds(k)} or {n} of them{_paren(k, True)}'
    return _per_joint(k, key, v, n)


def _vector3(k: Key, key: str, v, n):
    if isinstance(v, list) and len(v) == 3 and all(_finite(x) for x in v):
        return None
    return f"must be 3 finite numbers{_paren(k, True)}"


def _boolean(k: Key, key: str, v, n):
    return None if isinstance(v, bool) else "must be true or false"


def _enum(k: Key, key: str, v, n):
    words = k.type[len("enum:"):].split(",")
    return choice_reason(v, [int(w) if w.isdigit() else w for w in words], k.says)


def _string(k: Key, key: str, v, n):
    if isinstance(v, str) and (not k.nonempty or v.strip()) and (not k.pattern or re.search(k.pattern, v)):
        return None
    return f"must be {k.says or 'a string'}"


def _pin_cpus(k: Key, key: str, v, n):
    if v in ("auto", "off") or (isinstance(v, list) and len(v) == 2 and all(
            isinstance(c, int) and not isinstance(c, bool) and c >= 0 for c in v)):
        return None
    return 'must be "auto", "off" or [plant_cpu, controller_cpu] (CPU numbers >= 0)'


def _no_rule(k: Key, key: str, v, n):
    return None


def _got(reason):
    """A reason function whose refusal ends in ``, got VALUE``."""
    def wrapped(k: Key, key: str, v, n):
        text = reason(k, key, v, n)
        return None if text is None else f"{text}, got {v!r}"
    return wrapped


_REASONS = {"number": _got(_number), "integer": _got(_integer), "per_joint": _got(_per_joint),
            "arm": _got(_per_joint), "joint_damping": _got(_joint_damping), "vector3": _got(_vector3),
            "boolean": _got(_boolean), "enum": _enum, "string": _got(_string), "pin_cpus": _got(_pin_cpus)}


def _normal(k: Key, v, n):
    """A checked value as the parser keeps it: a number a float, a per-joint value ``n`` floats."""
    if k.type == "number":
        return float(v)
    if k.type == "per_joint" or (k.type in ("arm", "joint_damping") and not isinstance(v, str)):
        return tuple(float(x) for x in v) if isinstance(v, list) else (float(v),) * (n or 1)
    if k.type == "pin_cpus" and isinstance(v, list):
        return (int(v[0]), int(v[1]))
    return v
