"""common.toml_text: every value it writes reads back as the same value with tomllib."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from smcspo.common.toml_text import toml_literal


@pytest.mark.parametrize("value, expected", [
    (True, True), (np.bool_(False), False), (3, 3), (np.int64(-7), -7), (0.1, 0.1), (np.float32(0.5), 0.5),
    ("plain", "plain"), ('quote " backslash \\ newline \n tab \t é', 'quote " backslash \\ newline \n tab \t é'),
    ([1.0, 2.5], [1.0, 2.5]), (np.array([1, 2]), [1, 2]), ({"a": 1, "b c": [True]}, {"a": 1, "b c": [True]}),
    ([], []),
])
def test_a_value_reads_back_as_itself(value, expected):
    assert tomllib.loads(f"x = {toml_literal(value)}")["x"] == expected


def test_floats_are_exact_and_the_non_finite_ones_are_toml_words():
    x = 1.0 / 3.0
    assert tomllib.loads(f"x = {toml_literal(x)}")["x"] == x
    assert [toml_literal(v) for v in (math.inf, -math.inf)] == ["inf", "-inf"]
    assert math.isnan(tomllib.loads(f"x = {toml_literal(math.nan)}")["x"])


def test_a_value_toml_cannot_hold_is_named():
    with pytest.raises(TypeError, match=r"cannot write None \(NoneType\) as a TOML value"):
        toml_literal([1, None])
