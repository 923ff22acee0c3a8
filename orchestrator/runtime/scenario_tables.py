"""How a scenario's raw TOML tables are read: :class:`_Reader` (typed access through the one
checker of :mod:`.scenario_check`, whose errors name the file, the key and the rule), the key
check against the table schema with a close-match suggestion,
the ``table.key=value`` overrides of the command line (:func:`apply_override`, :class:`FlagOverride`)
and :func:`_blame_flag`, which names the flag that set a key instead of the file.
"""

from __future__ import annotations

import difflib
import tomllib
from pathlib import Path

from smcspo.common.errors import ScenarioError
from smcspo.orchestrator.runtime.scenario_check import check, choice_reason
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

    def value(self, key, default=None, n=None):
        """The value of ``key`` (``default`` when absent) checked against its type and rule in the
        key table (:func:`orchestrator.runtime.scenario_check.check`; ``n``: the joint count)."""
        return check(self.where, f"{self.table}.{key}", self.d.get(key, default), n)

    number = boolean = value

    def choice(self, key, default, choices=None):
        """``key``'s word: one of its ``enum:`` words in the key table, or of ``choices`` where
        they depend on other keys (the registry robots of a non-fake plant)."""
        if choices is None:
            return self.value(key, default)
        v = self.d.get(key, default)
        reason = choice_reason(v, choices)
        if reason is not None:
            raise self.err(key, reason)
        return v

    def vector(self, key, n, *, scale=1.0):
        """``key``'s per-joint value as ``n`` floats, times ``scale``."""
        return tuple(x * scale for x in self.value(key, None, n))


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
