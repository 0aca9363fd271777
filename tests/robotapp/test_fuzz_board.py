"""Fuzz: a broken board file is always a ConfigError with a message, never another exception."""
from __future__ import annotations

import tomllib

from hypothesis import given, settings, strategies as st

from hal.errors import ConfigError
from robotapp.config import load_board, parse_board

GOOD = tomllib.loads(open("boards/mock.toml").read())

scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**12, 10**12),
                    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8))
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                       st.dictionaries(st.text(max_size=6), inner, max_size=4)),
                      max_leaves=8)
keys = st.sampled_from(sorted({k for sec in GOOD.values() if isinstance(sec, dict) for k in sec} | {"driver", "x"}))


def _try(data):
    try:
        cfg = parse_board(data, "fuzz.toml")
    except ConfigError as exc:
        assert str(exc).startswith("fuzz.toml: ")
        return None
    return cfg


@given(section=st.sampled_from(sorted(k for k, v in GOOD.items() if isinstance(v, dict))), key=keys, value=values)
@settings(max_examples=300, deadline=None)
def test_one_spoiled_value(section, key, value):
    data = {k: (dict(v) if isinstance(v, dict) else v) for k, v in GOOD.items()}
    data[section][key] = value
    _try(data)


@given(data=st.dictionaries(st.text(max_size=10), values, max_size=6))
@settings(max_examples=200, deadline=None)
def test_arbitrary_tables(data):
    _try(data)


@given(raw=st.binary(max_size=200))
@settings(max_examples=200, deadline=None)
def test_arbitrary_bytes(tmp_path_factory, raw):
    p = tmp_path_factory.mktemp("b") / "board.toml"
    p.write_bytes(raw)
    try:
        load_board(p)
    except ConfigError:
        pass
