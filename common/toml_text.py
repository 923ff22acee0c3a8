"""Values as TOML text: what the scenario files, ``--set KEY=VALUE`` and the identification files read back.

One writer for every part that writes TOML (``plant.identify``'s ``[controller] J, B`` files, the
``--set`` overrides and CSV cells of ``orchestrator.recording.export``), so that a value is spelled
the same wherever it is written: floats exactly (``repr``; ``nan``, ``inf``, ``-inf``), booleans
``true``/``false``, strings as basic strings with JSON's escapes (which TOML shares), lists as
arrays, mappings as inline tables.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any

import numpy as np


def toml_literal(v: Any) -> str:
    """``v`` (number, bool, string, list, table; numpy scalars and arrays too) as a TOML value.

    Raises
    ------
    TypeError
        ``v`` (or an element of it) is of another type; the message names it.
    """
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        x = float(v)
        if math.isnan(x):
            return "nan"
        if math.isinf(x):
            return "inf" if x > 0 else "-inf"
        return repr(x)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, Mapping):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {toml_literal(x)}" for k, x in v.items()) + "}"
    if isinstance(v, (list, tuple, np.ndarray)):
        return "[" + ", ".join(toml_literal(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} ({type(v).__name__}) as a TOML value")
