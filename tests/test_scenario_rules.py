"""Every key's value rule, generated from the key table: a value breaking it is refused by the run
(through a ``--set`` override, the message naming the flag, the key and the checker's reason) and by
the exported JSON Schema; a value inside it is accepted by both. So the checker and the schema cannot
drift apart, and a rule is written once, in :data:`KEYS` (for the controller's own keys, in the
controller's table ``controller.config.RULES``, which ``KEYS`` reads)."""

import copy
import json
import math
import tomllib

import jsonschema
import pytest

from smcspo.common.errors import ParameterError, ScenarioError
from smcspo.controller.config import RULES, ControllerConfig
from smcspo.orchestrator.runtime.scenario import SCENARIO_DIR, apply_override, load_scenario
from smcspo.orchestrator.runtime.scenario_check import check
from smcspo.orchestrator.runtime.scenario_keys import KEYS, checked_elsewhere, json_schema

N = 7   # the joints of the scenarios used here (kuka_iiwa, fake7)

#: A scenario file with no key the tested ones could collide with (a [plant] armature, a goal, ...).
BARE = '[controller]\nJ = 1.0\nB = 0.1\n'

#: The other keys a value needs to be read at all (rules between keys).
CONTEXT = {"trajectory.cycles": ['trajectory.kind="cycles"']}

#: Accepted values that must also pass what is not a value rule (a URDF that reads), read in the bare
#: file (in the default, controller.identified = "auto" would first identify that arm: seconds).
ACCEPTED = {"robot.urdf": "pybullet_data:kuka_iiwa/model.urdf",
            # the projection interval's rules are between keys: lambda_min > alpha, lambda_max > lambda_min
            "controller.lambda_min": 5.0, "controller.lambda_max": 100.0}

#: The [controller] keys whose rule is the controller's (every field of ControllerConfig but dt, n_joints).
CONTROLLER_FIELDS = [f"controller.{name}" for name in RULES if name not in ("dt", "n_joints")]


def _bounded(k) -> bool:
    return any(getattr(k, f) is not None for f in ("gt", "ge", "le")) or k.whole


def _breaking(key: str) -> list:
    """Values that break ``key``'s type or rule, made from its entry in the table."""
    k, out = KEYS[key], []
    integer = k.type in ("integer", "sum_or_joint") or k.whole
    if k.gt is not None:
        out.append(k.gt)
    if k.ge is not None:
        out.append(k.ge - 1 if integer else k.ge - 0.5)
    if k.lt is not None:
        out.append(k.lt)
    if k.le is not None:
        out.append(k.le + 1)
    if integer:
        out.append((k.ge or 0) + 0.5)
    if k.type in ("per_joint", "arm", "joint_damping"):
        out += [[x] * N for x in out] + ["x"]
    elif k.type in ("number", "integer", "sum_or_joint"):
        out.append("x")
    elif k.type == "boolean":
        out += ["yes", 1]
    elif k.type.startswith("enum:"):
        words = k.type[len("enum:"):].split(",")
        out += [2, True] if words[0].isdigit() else ["nope", 1]
    elif k.type == "vector3":
        out += [[0, 1], ["a", 0, 0]]
    elif k.type == "pin_cpus":
        out += [[0, -1], [0], "first"]
    elif k.type == "string" and (k.nonempty or k.pattern):
        out += ["", "   ", 5]
    return out


def _accepted(key: str):
    """A value inside ``key``'s rule."""
    k = KEYS[key]
    if key in ACCEPTED:
        return ACCEPTED[key]
    integer = k.type in ("integer", "sum_or_joint") or k.whole
    if k.type.startswith("enum:"):
        word = k.type[len("enum:"):].split(",")[0]
        return int(word) if word.isdigit() else word
    if k.type == "string":
        return "{command}" if k.pattern else "."
    value = {"boolean": True, "vector3": [0.0, 0.0, 0.0], "pin_cpus": "off"}.get(k.type)
    if value is not None:
        return value
    if k.le is not None:
        return k.le
    if k.ge is not None:
        return int(k.ge) if integer else float(k.ge)
    return (int(k.gt) + 1 if integer else k.gt + 1.0) if k.gt is not None else 0.0


RULED = [key for key in KEYS if checked_elsewhere(key) is None and _breaking(key)]


def _toml(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, list):
        return "[" + ", ".join(map(_toml, v)) + "]"
    return json.dumps(v) if isinstance(v, str) else repr(v)


@pytest.fixture(scope="module")
def validator():
    return jsonschema.Draft202012Validator(json_schema())


@pytest.fixture(scope="module")
def bases(tmp_path_factory):
    bare = tmp_path_factory.mktemp("rules") / "bare.toml"
    bare.write_text(BARE)
    return [str(SCENARIO_DIR / "default.toml"), str(bare)]


def _raw(base: str, overrides: list[str]) -> dict:
    """The raw tables ``load_scenario`` validates: the file with the overrides applied."""
    with open(base, "rb") as f:
        raw = copy.deepcopy(tomllib.load(f))
    for o in overrides:
        apply_override(raw, o, "<test>")
    return raw


def _base_accepting(key: str, bases: list[str]) -> tuple[str, list[str]]:
    """The first base scenario (the default, else a bare file) in which ``key``'s accepted value loads."""
    errors = []
    for base in bases[1:] if key in ACCEPTED else bases:
        overrides = [*CONTEXT.get(key, []), f"{key}={_toml(_accepted(key))}"]
        try:
            load_scenario(base, overrides)
            return base, overrides
        except ScenarioError as exc:
            errors.append(str(exc))
    pytest.fail(f"{key} = {_accepted(key)!r} is refused in every base scenario: {errors}")


def test_every_checked_key_with_a_rule_is_covered():
    assert len(RULED) >= 50
    for key in ("time.dt", "runtime.grant_window", "imperfections.encoder_counts_per_rev", "plant.fmu.n_substeps",
                "plant.mujoco.n_substeps", "trajectory.cycles", "security.dir", "launcher.hosts.plant"):
        assert key in RULED, key
    assert set(CONTROLLER_FIELDS) <= set(RULED)
    assert len(CONTROLLER_FIELDS) == 31


def test_the_controller_keys_take_their_rule_from_the_controller():
    """KEYS' entry of a controller field is made from the field's rule: the same type, unit and bounds."""
    for key in CONTROLLER_FIELDS:
        k, r = KEYS[key], RULES[key.split(".", 1)[1]]
        assert (k.gt, k.ge, k.lt, k.le, k.unit) == (r.gt, r.ge, r.lt, r.le, r.unit), key
        assert k.type == (f"enum:{','.join(r.words)}" if r.kind == "enum" else r.kind), key
    schema = json_schema()["properties"]["controller"]["properties"]
    assert schema["h"] == {"type": "number", "minimum": 0, "exclusiveMaximum": 1,
                           "description": schema["h"]["description"]}
    assert schema["eps_o"]["anyOf"][0] == {"type": "number", "exclusiveMinimum": 0}
    assert schema["kernel"]["enum"] == ["auto", "native", "modular", "fused"]


def test_a_controller_rule_changed_in_its_table_changes_the_controller_and_the_run(monkeypatch):
    """ControllerConfig and the scenario layer read the rule from controller.config.RULES."""
    assert load_scenario("default", ["controller.t_start=0.5"]).controller_config().t_start == 0.5
    monkeypatch.setitem(RULES, "t_start", RULES["t_start"]._replace(gt=0.8))
    with pytest.raises(ParameterError, match=r"^t_start must be > 0\.8 \(s, the length"):
        ControllerConfig(J=1.0, t_start=0.5)
    with pytest.raises(ScenarioError, match=r"^--set controller\.t_start=0\.5: \[controller\]: t_start must be > 0\.8"):
        load_scenario("default", ["controller.t_start=0.5"])


@pytest.mark.parametrize("key", RULED)
def test_the_run_and_the_schema_agree_on_the_rule(key, validator, bases):
    base, accepted = _base_accepting(key, bases)
    assert validator.is_valid(_raw(base, accepted)), (key, _accepted(key))
    context = CONTEXT.get(key, [])
    for value in _breaking(key):
        setting = f"{key}={_toml(value)}"
        with pytest.raises(ScenarioError) as exc:
            check("W", key, value, N)
        reason = str(exc.value)[len("W: "):]
        with pytest.raises(ScenarioError) as exc:
            load_scenario(base, [*context, setting])
        assert str(exc.value) == f"--set {setting}: {reason}", (key, value)
        assert not validator.is_valid(_raw(base, [*context, setting])), (key, value)


def test_a_rule_changed_in_the_table_changes_the_run_and_the_schema(monkeypatch):
    """The parsers read the rule from the table: a tighter time.dt bound acts at once, in both."""
    assert load_scenario("default", ["time.dt=0.005"]).dt == 0.005
    monkeypatch.setitem(KEYS, "time.dt", KEYS["time.dt"]._replace(gt=0.01))
    with pytest.raises(ScenarioError, match=r"^--set time\.dt=0\.005: time\.dt: must be > 0\.01, got 0\.005$"):
        load_scenario("default", ["time.dt=0.005"])
    assert json_schema()["properties"]["time"]["properties"]["dt"]["exclusiveMinimum"] == 0.01


def test_a_per_joint_list_of_another_length_is_refused_by_the_run():
    """The joint count is the robot's: the schema cannot know it, the run does."""
    with pytest.raises(ScenarioError, match=r"initial\.qd0: must be 7 finite numbers \(one per joint\), got \[0, 0\]"):
        load_scenario("default", ["initial.qd0=[0, 0]"])
    with pytest.raises(ScenarioError, match=r"plant\.coulomb: must be a finite number >= 0 or 7 of them "
                                            r"\(one per joint, N m\), got \[1, 2\]$"):
        load_scenario("default", ["plant.coulomb=[1, 2]"])


def test_normalized_values():
    assert check("W", "time.dt", 1) == 1.0 and isinstance(check("W", "time.dt", 1), float)
    assert check("W", "initial.q0", 0.5, 3) == (0.5, 0.5, 0.5)
    assert check("W", "runtime.pin_cpus", [2, 3]) == (2, 3) and check("W", "runtime.pin_cpus", "auto") == "auto"
    assert check("W", "plant.armature", "robot", 7) == "robot"
    with pytest.raises(ScenarioError, match=r"^W: time\.dt: must be a finite number, got inf$"):
        check("W", "time.dt", math.inf)
    with pytest.raises(ScenarioError, match=r"^W: plant\.armature: must be a finite number >= 0 or 7 of them"):
        check("W", "plant.armature", "robots", 7)


def test_the_allowed_words_are_the_code_s():
    from smcspo.orchestrator.runtime.zenoh_transport import DEFAULT_TRANSPORT, TRANSPORTS
    from smcspo.plant.mujoco_plant import INTEGRATORS

    assert tuple(KEYS["runtime.transport"].type[len("enum:"):].split(",")) == TRANSPORTS
    assert KEYS["runtime.transport"].default == f'"{DEFAULT_TRANSPORT}"'
    assert tuple(KEYS["plant.mujoco.integrator"].type[len("enum:"):].split(",")) == INTEGRATORS
