"""What an FMU's modelDescription.xml says, as read by :func:`plant.fmi.read_fmu`: its variables
(:class:`FmuVariable`: name, value reference, causality, type, start values) and the FMU itself
(:class:`FmuInfo`: version, identifiers, step-size capabilities, the platforms it has a binary for).
"""

from __future__ import annotations

import dataclasses
import difflib
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from smcspo.common.errors import FmuError

#: Variable types per FMI version that :class:`FmuInstance` reads and writes.
REAL_TYPES = ("Real", "Float64")
INTEGER_TYPES = ("Integer", "Int32")
BOOLEAN_TYPES = ("Boolean",)


@dataclass(frozen=True)
class FmuVariable:
    """One model variable as the model description declares it."""

    name: str
    value_reference: int
    type: str
    causality: str
    variability: str
    start: object
    unit: str | None
    description: str | None
    size: int = 1                # elements: > 1 for an FMI 3.0 array variable
    element: int | None = None   # 0-based element of the array ``name[j]`` refers to

    def start_values(self) -> list[float]:
        """The start value(s) as ``size`` numbers (0 where none is declared)."""
        start = self.start
        if start is None:
            return [0.0] * self.size
        items = str(start).split() if isinstance(start, str) else list(np.ravel(start))
        conv = [1.0 if str(x).lower() == "true" else 0.0 if str(x).lower() == "false" else float(x) for x in items]
        if len(conv) == 1 and self.size > 1:
            conv = conv * self.size
        return conv if len(conv) == self.size else [0.0] * self.size


@dataclass(frozen=True)
class FmuInfo:
    """What :func:`read_fmu` learnt about an FMU file before running it.

    Attributes
    ----------
    path : Path
        The ``.fmu`` file.
    fmi_version : str
        ``"2.0"`` or ``"3.0"``.
    model_identifier : str
        Co-simulation model identifier (the shared library's name).
    guid : str
        ``guid`` (FMI 2.0) or ``instantiationToken`` (FMI 3.0).
    variables : dict
        ``{name: FmuVariable}`` in model-description order.
    platforms : tuple of str
        Binary folders the archive holds (``binaries/<platform>/``).
    default_step : float or None
        ``DefaultExperiment/stepSize``, s.
    problems : tuple of str
        Findings of fmpy's validator (empty if none).
    """

    path: Path
    fmi_version: str
    model_identifier: str
    guid: str
    variables: dict[str, FmuVariable]
    platforms: tuple[str, ...]
    default_step: float | None
    problems: tuple[str, ...]
    model_description: object = field(repr=False, compare=False)

    @property
    def label(self) -> str:
        return f"FMU {self.path.name} ({self.model_identifier}, FMI {self.fmi_version})"

    def variable(self, name: str, *, role: str = "variable") -> FmuVariable:
        """The variable called ``name``; :class:`FmuError` naming close matches if absent.

        ``base[j]`` also names element ``j`` (1-based) of an FMI 3.0 array variable ``base``.
        """
        try:
            return self.variables[name]
        except KeyError:
            m = re.fullmatch(r"(.+)\[(\d+)\]", name)
            base = self.variables.get(m.group(1)) if m else None
            if base is not None and base.size > 1:
                j = int(m.group(2))
                if not 1 <= j <= base.size:
                    raise FmuError(f"{self.label}: {role} {name!r}: the array {base.name!r} has elements "
                                   f"1..{base.size}") from None
                return dataclasses.replace(base, name=name, size=1, element=j - 1)
            close = difflib.get_close_matches(name, self.variables.keys(), n=5, cutoff=0.5)
            hint = f"; close matches: {', '.join(close)}" if close else ""
            some = ", ".join(list(self.variables)[:12])
            raise FmuError(
                f"{self.label}: {role} {name!r} is not a variable of the FMU{hint} "
                f"(it has {len(self.variables)} variables, e.g. {some})"
            ) from None
