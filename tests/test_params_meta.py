"""Parameter metadata (docs/parameters.md): one source on the configuration fields, the
generated reference files current, and ranges enforced on every way in."""

from __future__ import annotations

import dataclasses
import json
import re
import tomllib
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ams_fc.firmware import PARAM_GROUPS, FirmwareConfig
from ams_fc.params import field_meta
from tools import gen_params

PARAMS = gen_params.store()
FLOATS = [s for s in PARAMS.specs.values() if s.kind == "float"]


def _fields_without_metadata(cls: type, path: str) -> list[str]:
    missing = []
    for f in dataclasses.fields(cls):
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else None
        sub = type(default) if dataclasses.is_dataclass(default) else None
        if sub is not None:
            missing += _fields_without_metadata(sub, f"{path}.{f.name}")
        elif field_meta(f) is None:
            missing.append(f"{path}.{f.name}")
    return missing


def test_every_configuration_field_declares_its_metadata() -> None:
    """A field added without ams_fc.params.param (description, unit, range) fails here."""
    missing = _fields_without_metadata(FirmwareConfig, "FirmwareConfig")
    assert not missing, f"declare these fields with ams_fc.params.param(...): {missing}"
    assert all(spec.meta is not None for spec in PARAMS.specs.values())
    assert {name.split("_", 1)[0] for name in PARAMS.specs} <= set(PARAM_GROUPS)


def test_every_default_lies_in_its_range() -> None:
    for spec in PARAMS.specs.values():
        spec.check_range(spec.default)  # raises with the name if not


def test_the_generated_reference_files_are_current() -> None:
    assert gen_params.MARKDOWN.read_text(encoding="utf-8") == gen_params.parameters_markdown(
        PARAMS
    ), "docs/parameters.md is out of date: run python -m tools.gen_params"
    assert gen_params.JSON.read_text(encoding="utf-8") == gen_params.parameters_json(PARAMS), (
        "docs/parameters.json is out of date: run python -m tools.gen_params"
    )
    assert gen_params.main(["--check"]) == 0


def test_parameters_json_has_the_component_metadata_shape() -> None:
    """The keys and types of MAVLink's parameter.schema.json (what QGC reads)."""
    doc = json.loads(gen_params.JSON.read_text(encoding="utf-8"))
    assert set(doc) == {"version", "parameters"} and doc["version"] >= 2
    allowed = {"name", "type", "shortDesc", "longDesc", "units", "default", "decimalPlaces",
               "min", "max", "increment", "rebootRequired", "group", "category", "volatile",
               "values", "bitmask"}  # fmt: skip
    names = [p["name"] for p in doc["parameters"]]
    assert names == list(PARAMS.specs)
    for p in doc["parameters"]:
        assert set(p) <= allowed and re.fullmatch(r"[.\-a-zA-Z0-9_{}]{1,16}", p["name"]), p
        assert p["type"] in ("Float", "Int32") and p["shortDesc"]
        assert p.get("min", -float("inf")) <= p["default"] <= p.get("max", float("inf"))
    by_name = {p["name"]: p for p in doc["parameters"]}
    assert by_name["COM_LND_SPD"]["units"] == "m/s"
    assert [v["description"] for v in by_name["MRAC_ATT"]["values"]] == ["exact", "small_angle"]


def test_a_value_outside_the_range_is_refused_and_nothing_changes() -> None:
    store = gen_params.store()
    spec = store.specs["COM_LND_SPD"]
    assert spec.meta is not None and spec.meta.max is not None
    generation = store.generation
    with pytest.raises(ValueError, match=r"^COM_LND_SPD: 5 is above the maximum 3 m/s"):
        store.set("COM_LND_SPD", 5.0)
    with pytest.raises(ValueError, match=r"below the minimum"):
        store.set("EKF_ARM_ENC_BIT", 2)
    assert store.get("COM_LND_SPD") == spec.default and store.generation == generation


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(FLOATS), st.floats(-1e7, 1e7, allow_nan=False))
def test_the_range_decides_before_the_dataclass(spec, value) -> None:
    """Outside [min, max] always refused for the range; inside, only the dataclass's own
    validation (well-definedness) may still refuse."""
    store = gen_params.store()
    meta = spec.meta
    outside = (meta.min is not None and value < meta.min) or (
        meta.max is not None and value > meta.max
    )
    try:
        store.set(spec.name, value)
    except ValueError as err:
        assert outside == ("minimum" in str(err) or "maximum" in str(err)), err
    else:
        assert not outside and store.get(spec.name) == value


def test_the_shipped_parameter_files_are_within_range() -> None:
    for path in sorted(Path(gen_params.__file__).parent.glob("params/*.toml")):
        store = gen_params.store()
        for name, value in tomllib.loads(path.read_text(encoding="utf-8")).items():
            store.set(name, value)  # raises, naming the parameter, if out of range
