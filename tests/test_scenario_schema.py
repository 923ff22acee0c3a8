"""The JSON Schema of a scenario file: made from the typed key description, shipped, and every
shipped scenario valid against it; the parser accepts exactly the keys it describes."""

import dataclasses
import json
import tomllib
from pathlib import Path

import jsonschema
import pytest

from smcspo.common.errors import ScenarioError
from smcspo.controller.adaptive import ControllerConfig
from smcspo.orchestrator.commands.cli import main
from smcspo.orchestrator.runtime.scenario import SCENARIO_DIR, SCHEMA, parse_scenario
from smcspo.orchestrator.runtime.scenario_keys import KEYS, TYPES, json_schema, json_schema_text, type_schema

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "orchestrator" / "runtime" / "scenario.schema.json"
SCENARIOS = sorted(SCENARIO_DIR.glob("*.toml"))


@pytest.fixture(scope="module")
def validator():
    schema = json.loads(SHIPPED.read_text())
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


def test_the_shipped_schema_is_the_generated_one():
    assert SHIPPED.read_text() == json_schema_text(), \
        "regenerate: smcspo scenarios --schema > orchestrator/runtime/scenario.schema.json"


def test_smcspo_scenarios_schema_prints_it(capsys):
    assert main(["scenarios", "--schema"]) == 0
    assert json.loads(capsys.readouterr().out) == json_schema()


@pytest.mark.parametrize("path", SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_every_shipped_scenario_is_valid(path, validator):
    data = tomllib.loads(path.read_text())
    errors = [f"{'.'.join(map(str, e.path))}: {e.message}" for e in validator.iter_errors(data)]
    assert not errors, errors


def test_the_schema_refuses_what_the_parser_refuses(validator):
    base = tomllib.loads((SCENARIO_DIR / "default.toml").read_text())
    unknown = {**base, "time": {**base.get("time", {}), "dtt": 0.001}}
    assert not validator.is_valid(unknown)
    with pytest.raises(ScenarioError, match=r"unknown key 'time\.dtt'; did you mean 'time\.dt'\?"):
        parse_scenario(unknown, "<test>")
    assert not validator.is_valid({**base, "plant": {**base.get("plant", {}), "kind": "bullet"}})
    assert not validator.is_valid({**base, "runtime": {"realtime": "yes"}})
    assert not validator.is_valid({**base, "initial": {"q0": ["a"]}})
    assert validator.is_valid({**base, "plant": {**base.get("plant", {}), "armature": "robot"}})


def test_the_key_description_is_complete_and_typed():
    controller = {k.split(".", 1)[1] for k in KEYS if k.startswith("controller.")}
    fields = {f.name for f in dataclasses.fields(ControllerConfig)} - {"dt", "n_joints"}
    assert controller == fields | {"implementation", "fmu_path", "identified", "identified_table"}
    for key, k in KEYS.items():
        assert k.type in TYPES or k.type.startswith("enum:"), key
        assert type_schema(k.type) and k.meaning, key
    assert set(SCHEMA) == {k.split(".")[0] for k in KEYS}
