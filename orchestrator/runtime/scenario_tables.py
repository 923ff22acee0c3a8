"""How a scenario's raw TOML tables are read: :class:`_Reader` (typed access whose errors name the
file, the key and the rule), the key check against the table schema with a close-match suggestion,
the ``table.key=value`` overrides of the command line (:func:`apply_override`, :class:`FlagOverride`)
and :func:`_blame_flag`, which names the flag that set a key instead of the file.
"""

from __future__ import annotations

import difflib
import math
import tomllib
from pathlib import Path

from smcspo.common.errors import ScenarioError
from smcspo.orchestrator.runtime.scenario_model import REPO_ROOT


def _check_keys(where: str, table: dict, schema, prefix: str) -> None:
    allowed = schema if isinstance(schema, (tuple, list)) else tuple(schema)
    for key, value in table.items():
        dotted = f"{prefix}{key}"
        if key not in allowed:
            hint = difflib.get_close_matches(key, allowed, n=1)
            raise ScenarioError(f"{where}: unknown key {dotted!r}"
                                + (f"; did you mean '{prefix}{hint[0]}'?" if hint
                                   else f"; allowed in [{prefix.rstrip('.')}]: {', '.join(allowed)}"))
        sub = schema.get(key) if isinstance(schema, dict) else None
        if isinstance(sub, (tuple, list, dict)):
            if not isinstance(value, dict):
                raise ScenarioError(f"{where}: {dotted!r} must be a table")
            _check_keys(where, value, sub, f"{dotted}.")


def _parse_value(text: str):
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text  # a bare word: a string


def apply_override(raw: dict, assignment: str, where: str) -> None:
    """Apply ``table.key=value`` (value in TOML syntax; a bare word is a string) to ``raw``."""
    path, sep, value = assignment.partition("=")
    path = path.strip()
    if not sep or not path or "." not in path:
        raise ScenarioError(f"{where}: override {assignment!r} must look like table.key=value "
                            f"(e.g. controller.eps_o=0.1)")
    *tables, key = path.split(".")
    node = raw
    for t in tables:
        node = node.setdefault(t, {})
        if not isinstance(node, dict):
            raise ScenarioError(f"{where}: override {assignment!r}: {t!r} is not a table")
    if tables == ["robot"] and key in _ROBOT_KEYS:  # robot.name and robot.urdf replace each other
        for other in _ROBOT_KEYS:
            node.pop(other, None)
    node[key] = _parse_value(value.strip())


#: The two ways of naming the robot ([robot] name = registry name, urdf = file); exclusive.
_ROBOT_KEYS = ("name", "urdf")


class _Reader:
    """Typed access to one raw table with file/key-naming errors."""

    def __init__(self, where: str, raw: dict, table: str):
        self.where, self.table = where, table
        self.d = raw.get(table, {})

    def err(self, key: str, reason: str) -> ScenarioError:
        return ScenarioError(f"{self.where}: {self.table}.{key}: {reason}")

    def get(self, key, default=None):
        return self.d.get(key, default)

    def number(self, key, default, *, positive=False, minimum=None):
        v = self.d.get(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise self.err(key, f"must be a finite number, got {v!r}")
        if positive and v <= 0:
            raise self.err(key, f"must be > 0, got {v!r}")
        if minimum is not None and v < minimum:
            raise self.err(key, f"must be >= {minimum}, got {v!r}")
        return float(v)

    def choice(self, key, default, choices):
        v = self.d.get(key, default)
        if v not in choices:
            hint = difflib.get_close_matches(str(v), [str(c) for c in choices], n=1)
            raise self.err(key, f"must be one of {list(choices)}, got {v!r}"
                           + (f"; did you mean {hint[0]!r}?" if hint else ""))
        return v

    def boolean(self, key, default):
        v = self.d.get(key, default)
        if not isinstance(v, bool):
            raise self.err(key, f"must be true or false, got {v!r}")
        return v

    def vector(self, key, n, *, scale=1.0):
        v = self.d[key]
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            v = [v] * n
        if not isinstance(v, list) or len(v) != n or not all(
                isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v):
            raise self.err(key, f"must be {n} finite numbers (one per joint), got {v!r}")
        return tuple(float(x) * scale for x in v)


def _resolve_path(text: str, base: Path) -> Path:
    p = Path(text)
    if p.is_absolute():
        return p
    for root in (base, REPO_ROOT, Path.cwd()):
        if (root / p).is_file():
            return (root / p).resolve()
    return (base / p).resolve()


class FlagOverride(str):
    """A ``table.key=value`` override set by a command-line flag; ``flag`` is that flag as typed
    (``--duration -3.0``), so that an error about its key names the flag, not the scenario file."""

    flag: str | None

    def __new__(cls, text: str, flag: str | None = None):
        obj = super().__new__(cls, text)
        obj.flag = flag
        return obj


def _flag_of(override: str) -> str:
    """How the user gave ``override``: its flag, or ``--set table.key=value``."""
    return getattr(override, "flag", None) or f"--set {override}"


def _blame_flag(exc: ScenarioError, where: str, overrides) -> ScenarioError:
    """``exc`` with the flag that set the key it names in place of the file ``where``.

    Messages of :func:`parse_scenario` read ``WHERE: table.key: reason`` (or ``WHERE:
    [controller]: key reason`` for the controller's own checks); when an override set that
    key, the last one that did is named instead of the file."""
    import re

    msg, prefix = str(exc), f"{where}: "
    if not overrides or not msg.startswith(prefix):
        return exc
    rest = msg[len(prefix):]
    m = (re.match(r"\[(\w+)\]: (\w+)\b", rest) or re.match(r"([\w.]+): ", rest)
         or re.match(r"unknown key '([\w.]+)'", rest))
    if m is None:
        return exc
    key = f"{m.group(1)}.{m.group(2)}" if m.lastindex == 2 else m.group(1)
    for o in reversed(tuple(overrides)):
        if o.partition("=")[0].strip() == key:
            return ScenarioError(f"{_flag_of(o)}: {rest}")
    return exc
