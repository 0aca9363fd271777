"""Fuzz: a broken scenario file or --fault argument is a ConfigError naming the file and key,
never another exception; and the geometry of whatever parses builds."""
from __future__ import annotations

import tomllib

from hypothesis import given, settings, strategies as st

from hal.errors import ConfigError
from hal.sim.geometry import build
from hal.sim.scenario import load_scenario, parse_fault_arg, parse_scenario, resolve

GOOD = tomllib.loads(resolve("two-obstacles").read_text())

scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**9, 10**9),
                    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8))
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                       st.dictionaries(st.text(max_size=6), inner, max_size=3)),
                      max_leaves=8)


def _copy(data):
    if isinstance(data, dict):
        return {k: _copy(v) for k, v in data.items()}
    if isinstance(data, list):
        return [_copy(v) for v in data]
    return data


def _paths(data, prefix=()):
    """Every (container, key) in the scenario, to spoil one of them."""
    items = data.items() if isinstance(data, dict) else enumerate(data)
    for k, v in items:
        yield data, k
        if isinstance(v, (dict, list)):
            yield from _paths(v, prefix + (k,))


PATHS = len(list(_paths(GOOD)))


@given(which=st.integers(0, PATHS - 1), value=values)
@settings(max_examples=300, deadline=None)
def test_one_spoiled_value(which, value):
    data = _copy(GOOD)
    container, key = list(_paths(data))[which]
    container[key] = value
    try:
        build(parse_scenario(data, "fuzz.toml"))
    except ConfigError as exc:
        assert str(exc).startswith("fuzz.toml: ")


@given(text=st.text(max_size=30))
@settings(max_examples=300, deadline=None)
def test_fault_arguments(text):
    try:
        parse_fault_arg(text)
    except ConfigError:
        pass


@given(raw=st.binary(max_size=300))
@settings(max_examples=150, deadline=None)
def test_arbitrary_bytes(tmp_path_factory, raw):
    p = tmp_path_factory.mktemp("s") / "scenario.toml"
    p.write_bytes(raw)
    try:
        load_scenario(str(p))
    except ConfigError:
        pass
