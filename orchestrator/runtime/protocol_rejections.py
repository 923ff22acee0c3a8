"""What receivers do with the messages they refuse, and why a HELLO was refused.

:class:`Rejections` counts refused messages by reason (numbers blanked, so a replayed run gives
a handful of reasons, not one per step); :func:`scenario_difference` names the scenario keys at
which a participant's HELLO differs from the orchestrator's own.
"""

from __future__ import annotations

import re


class Rejections:
    """Messages that failed validation, grouped by reason (the reason with its numbers blanked).

    ``counts[reason]`` is how many; ``examples[reason]`` the first few full messages (with their
    step numbers). A replay of a whole run gives a handful of reasons, not one per step.
    """

    EXAMPLES = 3

    def __init__(self) -> None:
        self.counts: dict[str, int] = {}
        self.examples: dict[str, list[str]] = {}
        self.total = 0

    def add(self, exc: Exception) -> int:
        """Count one rejected message; return the total so far."""
        text = str(exc)
        reason = _NUMBER_RE.sub("#", _BYTES_RE.sub("b'...'", text))[:120]
        self.counts[reason] = self.counts.get(reason, 0) + 1
        ex = self.examples.setdefault(reason, [])
        if len(ex) < self.EXAMPLES:
            ex.append(text[:200])
        self.total += 1
        return self.total

    def summary(self) -> list[dict]:
        """``[{"reason", "count", "examples"}]``, most frequent first (the JSON summary's form)."""
        return [{"reason": r, "count": c, "examples": list(self.examples.get(r, ()))}
                for r, c in sorted(self.counts.items(), key=lambda rc: -rc[1])]

    def lines(self) -> list[str]:
        """One line per reason: ``count x reason (e.g. example; example)``."""
        return [f"{d['count']} x {d['reason']} (e.g. {'; '.join(d['examples'])})" for d in self.summary()]

    def __bool__(self) -> bool:
        return self.total > 0


_BYTES_RE = re.compile(r"b'(?:[^'\\]|\\.)*'|b\"(?:[^\"\\]|\\.)*\"")
_NUMBER_RE = re.compile(r"-?\b\d+(?:\.\d+)?(?:e[-+]?\d+)?\b|\b[0-9a-f]{12,}\b")



def scenario_difference(theirs: bytes, ours: bytes, limit: int = 3) -> list[str]:
    """The dotted keys at which two scenario physics descriptions (JSON) differ, with both values.

    ``["controller.lambda_d_ini: participant 30.0, orchestrator 10.0", ...]``, at most
    ``limit`` entries (then ``"... and N more"``); ``[]`` if either is missing or not a
    JSON object (the description is diagnostic: a bad one only loses the detail). ``robot``
    and ``urdf_sha256`` (a URDF arm's content hash) come first when they differ.
    """
    import json

    try:
        a, b = json.loads(theirs.decode()), json.loads(ours.decode())
    except (UnicodeDecodeError, ValueError):
        return []
    if not isinstance(a, dict) or not isinstance(b, dict):
        return []
    missing = object()
    out: list[str] = []

    def show(v) -> str:
        if v is missing:
            return "(absent)"
        text = json.dumps(v, sort_keys=True)
        return text if len(text) <= 60 else text[:57] + "..."

    def walk(x, y, path: str) -> None:
        if isinstance(x, dict) and isinstance(y, dict):
            for k in sorted(set(x) | set(y)):
                walk(x.get(k, missing), y.get(k, missing), f"{path}.{k}" if path else str(k))
        elif x != y:
            out.append(f"{path}: participant {show(x)}, orchestrator {show(y)}")

    walk(a, b, "")
    # the arm first: another robot or URDF explains the values derived from it (J, armature, ...)
    out.sort(key=lambda line: not line.startswith(("robot:", "urdf_sha256:")))
    if len(out) > limit:
        out = out[:limit] + [f"... and {len(out) - limit} more"]
    return out
