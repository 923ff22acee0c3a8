"""ControllerConfig's rules are data (controller.config.RULES), one per field, checked by one function:
values generated from each rule are refused or accepted by the config; the seeker, which checks its
own settings again for direct use, refuses the same values; the rules between fields stay."""

import dataclasses
import math

import pytest

from smcspo.common.errors import ParameterError
from smcspo.controller.config import RULES, ControllerConfig, check_field
from smcspo.controller.costs import unit_scale
from smcspo.controller.es import ExtremumSeeker, omega_rad_per_sample

N = 3
DEFAULTS = {f.name: f.default for f in dataclasses.fields(ControllerConfig)}


def _breaking(name: str) -> list:
    """Values that break the rule of field ``name``, made from its entry in RULES."""
    r, out = RULES[name], []
    integer = r.kind in ("integer", "sum_or_joint")
    if r.gt is not None:
        out.append(r.gt)
    if r.ge is not None:
        out.append(r.ge - 1 if integer else r.ge - 0.5)
    if r.lt is not None:
        out.append(r.lt)
    if r.le is not None:
        out.append(r.le + 1)
    if r.kind == "per_joint":
        out += [[1.0] * (N - 1) + [x] for x in out] + ["x"] + ([math.inf] if r.finite else [])
    elif r.kind == "number":
        out += ["x", True, math.inf, math.nan]
    elif integer:
        out += [(r.ge or 0) + 0.5, "x", True] + ([N] if r.kind == "sum_or_joint" else [])
    elif r.kind == "boolean":
        out += [1, "yes"]
    elif r.kind == "enum":
        out += ["nope", 1, r.words[0].upper()]
    elif r.kind == "vector3":
        out += [[0, 1], ["a", 0, 0], [math.inf, 0, 0], 5]
    return out


def _accepted(name: str) -> list:
    """Values inside the rule of field ``name`` (its default where the rule has no bounds: the rules
    between fields, such as lambda_min > alpha, then hold)."""
    r = RULES[name]
    if r.kind in ("enum", "sum_or_joint"):
        return [r.words[0]] + ([0, N - 1] if r.kind == "sum_or_joint" else [])
    if r.kind == "boolean":
        return [True, False]
    if r.ge is not None:
        return [r.ge if r.kind == "integer" else float(r.ge)]
    if r.gt is not None:
        return [r.gt + 1]
    return [DEFAULTS[name]]


def _config(name: str, value) -> ControllerConfig:
    if name == "J":
        return ControllerConfig(J=value, n_joints=N)
    if name == "n_joints":
        return ControllerConfig(J=1.0, n_joints=value)
    return ControllerConfig(J=[1.0] * N, **{name: value})


def test_every_field_has_its_rule_in_the_dataclass_order():
    assert list(RULES) == [f.name for f in dataclasses.fields(ControllerConfig)]


@pytest.mark.parametrize("name", list(RULES))
def test_the_config_keeps_each_field_s_rule(name):
    for value in _breaking(name):
        with pytest.raises(ParameterError, match=rf"^{name} must "):
            _config(name, value)
        with pytest.raises(ParameterError, match=rf"^{name} must "):
            check_field(name, value, N)
    for value in _accepted(name):
        cfg = _config(name, value)
        assert getattr(cfg, name) == pytest.approx(check_field(name, value, N)), (name, value)


#: The settings the seeker checks itself (it may be made without a ControllerConfig).
SEEKER = {"h": "h", "omega": "omega", "alpha": "alpha", "gamma": "gamma", "es_update": "update",
          "fade_end": "fade_end", "cycle_samples": "cycle_samples", "cycle_offset": "cycle_offset",
          "cycle_target": "cycle_target", "cycle_settle": "cycle_settle", "cycle_rearm": "cycle_rearm"}


@pytest.mark.parametrize("name", list(SEEKER))
def test_the_seeker_refuses_what_the_rule_refuses(name):
    """Two checks of one rule cannot drift: the values breaking RULES' bound break the seeker's check."""
    numbers = [v for v in _breaking(name) if isinstance(v, (int, float)) and not isinstance(v, bool)
               and math.isfinite(v)]
    words = [v for v in _breaking(name) if isinstance(v, str)] if RULES[name].kind == "enum" else []
    assert numbers or words
    for value in numbers + words:
        with pytest.raises(ParameterError):
            ExtremumSeeker([10.0], **{SEEKER[name]: value})
    for value in _accepted(name):
        ExtremumSeeker([10.0], **{SEEKER[name]: value})


def test_the_unit_words_are_the_ones_the_cost_and_the_seeker_read():
    for word in RULES["cost_unit"].words:
        assert unit_scale(word) > 0
    for word in RULES["omega_unit"].words:
        assert omega_rad_per_sample(0.4, word, 0.002) > 0


def test_messages_say_the_unit_and_a_close_word():
    with pytest.raises(ParameterError,
                       match=r"^J must be finite and > 0 for every joint \(kg m\^2\), got \[1\.0, -1\.0\]$"):
        ControllerConfig(J=[1.0, -1.0])
    with pytest.raises(ParameterError, match=r"^cost must be one of \('es', 'ie', 'ise', 'tise'\), got 'tse'; "
                                             r"did you mean 'tise'\?$"):
        ControllerConfig(J=1.0, cost="tse")
    with pytest.raises(ParameterError, match=r"^fade_end must be >= 0 \(s; 0 = no fade\), got -1\.0$"):
        ControllerConfig(J=1.0, fade_end=-1.0)
    assert ControllerConfig(J=1.0, tau_max=math.inf).tau_max.tolist() == [math.inf]


@pytest.mark.parametrize("kw, match", [
    (dict(es_mode="shared", lambda_min=[1.0, 2.0]), r"^lambda_min must be the same for every joint in es_mode"),
    (dict(shared_cost=2), r"^shared_cost must be 'sum' or a joint index in 0\.\.1, got 2$"),
    (dict(eps_o=[0.1, 0.1, 0.1]), r"^eps_o must be a scalar or have shape \(2,\)"),
    (dict(lambda_min=0.5), r"^lambda_min must be > alpha = 0\.5"),
    (dict(fade_start=2.0, fade_end=1.0), r"^the dither fade needs 0 <= fade_start < fade_end"),
    (dict(omega=4.0), r"^omega must be in \(0, pi\) rad/sample"),
    (dict(omega=300.0, omega_unit="hz"), r"^omega must be in \(0, pi\) rad/sample"),
    (dict(es_update="cycle"), r"cycle_samples >= 2"),
])
def test_the_rules_between_fields_stay(kw, match):
    with pytest.raises(ParameterError, match=match):
        ControllerConfig(J=[1.0, 1.0], **kw)
