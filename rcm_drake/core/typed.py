"""Config dataclasses from plain YAML data, with one-line errors: the structure and
types checked before Drake's ``yaml_load_typed`` sees the data (an unknown key at any
depth names the keys allowed there), then Drake's loader over the defaults. Used by
the scenario loader and by every RCM law that loads its own ``law_settings``."""
from __future__ import annotations

import dataclasses
import re
import types
import typing

from pydrake.common.yaml import yaml_dump, yaml_load_typed

from rcm_drake.core.checks import ScenarioError

__all__ = ["config_fields", "union_members", "describe", "check_types", "one_line", "load_typed"]


def config_fields(tp) -> dict | None:
    """name -> type of a config class (a dataclass, or a Drake C++ config bound
    with DefAttributesUsingSerialize, e.g. MultibodyPlantConfig); None otherwise."""
    if dataclasses.is_dataclass(tp):
        hints = typing.get_type_hints(tp)
        return {f.name: hints[f.name] for f in dataclasses.fields(tp)}
    if isinstance(tp, type) and hasattr(tp, "__fields__"):
        return {f.name: f.type for f in tp.__fields__}
    return None


def union_members(tp) -> tuple | None:
    """The member types of a Union (``str | RobotFile``), None for any other type."""
    return typing.get_args(tp) if typing.get_origin(tp) in (typing.Union, types.UnionType) else None


def describe(tp) -> str:
    """What a value of type ``tp`` looks like in YAML, for error messages."""
    if union_members(tp):
        return " or ".join(describe(m) for m in union_members(tp))
    fields = config_fields(tp)
    if fields is not None:
        return "a mapping with keys " + ", ".join(fields)
    if typing.get_origin(tp) is list:
        (inner,) = typing.get_args(tp)
        return f"a list of {describe(inner).removeprefix('a ').removeprefix('an ')}"
    if tp is dict:
        return "a mapping"
    return {float: "a number", int: "an integer", bool: "true or false",
            str: "a string", type(None): "null"}.get(tp, str(tp))


#: A number in exponent form without a decimal point (``6e-6``): YAML 1.1 (Drake's
#: untyped reader) leaves it a string, Drake's typed loader reads it as the number.
_EXPONENT_NUMBER = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)[eE][+-]?\d+")

_SCALAR_OK = {
    float: lambda v: (isinstance(v, (int, float)) and not isinstance(v, bool)
                      or isinstance(v, str) and _EXPONENT_NUMBER.fullmatch(v) is not None),
    int: lambda v: isinstance(v, int) and not isinstance(v, bool),
    bool: lambda v: isinstance(v, bool),
    str: lambda v: isinstance(v, str),
    dict: lambda v: isinstance(v, dict),  # a free mapping (checked by its owner)
    type(None): lambda v: v is None,  # the None of an Optional (YAML null)
}


def check_types(value, tp, where: str) -> None:
    """Raise ScenarioError naming ``where`` if ``value`` (plain YAML data) does not
    fit ``tp``: unknown keys at any depth, wrong types."""
    fields = config_fields(tp)
    if fields is not None:
        if not isinstance(value, dict):
            raise ScenarioError(f"{where or 'scenario'}: expected {describe(tp)}; got {value!r}")
        for key, sub in value.items():
            path = f"{where}.{key}" if where else str(key)
            if key not in fields:
                raise ScenarioError(
                    f"{path}: unknown key; allowed keys here: {', '.join(fields) or 'none'}")
            check_types(sub, fields[key], path)
        return
    if union_members(tp):  # a mapping: the dataclass member its tag names (or the first)
        for member in union_members(tp):
            if isinstance(value, dict) and config_fields(member) is not None and (
                    value.get("_tag", f"!{member.__name__}") == f"!{member.__name__}"):
                return check_types({k: v for k, v in value.items() if k != "_tag"}, member, where)
            if not isinstance(value, dict) and member in _SCALAR_OK and _SCALAR_OK[member](value):
                return
        raise ScenarioError(f"{where}: expected {describe(tp)}; got {value!r}")
    if typing.get_origin(tp) is list:
        (inner,) = typing.get_args(tp)
        if not isinstance(value, list):
            raise ScenarioError(f"{where}: expected {describe(tp)}; got {value!r}")
        for i, item in enumerate(value):
            check_types(item, inner, f"{where}[{i}]")
        return
    if not _SCALAR_OK[tp](value):
        raise ScenarioError(f"{where}: expected {describe(tp)}; got {value!r}")


def one_line(error) -> str:
    return " ".join(str(error).split())


def load_typed(schema, data: dict | None, where: str, defaults=None):
    """``data`` (plain YAML data, a mapping) merged over ``defaults`` (or the
    schema's own defaults) into a new ``schema`` object by Drake's ``yaml_load_typed``;
    its structure is checked first (:func:`check_types`, field paths prefixed by
    ``where``). Raises ScenarioError with one line naming the field."""
    data = {} if data is None else data
    check_types(data, schema, where)
    try:
        return yaml_load_typed(schema=schema, data=yaml_dump(data) if data else "{}",
                               defaults=defaults if defaults is not None else schema())
    except Exception as e:  # noqa: BLE001 - the types were checked; report anything left as ours
        raise ScenarioError(f"{where}: {one_line(e)}") from None
