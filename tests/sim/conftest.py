"""Helpers for the sim tests: a hal on the sim board with a scenario given as a dict."""
from __future__ import annotations

import tomllib

import pytest

from hal.board import build_hal
from robotapp.config import load_board

MS = 1_000_000


def toml_dump(data: dict) -> str:
    """A tiny TOML writer for the scenario dicts the tests build (tables, arrays of tables, values)."""
    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v.replace('"', '\\"') + '"'
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(val(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {val(x)}" for k, x in v.items()) + " }"
        return repr(v)
    lines, tables = [], []
    for k, v in data.items():
        if isinstance(v, dict):
            tables.append((f"[{k}]", v))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            for item in v:
                tables.append((f"[[{k}]]", item))
        else:
            lines.append(f"{k} = {val(v)}")
    for head, body in tables:
        lines.append(head)
        lines += [f"{k} = {val(x)}" for k, x in body.items()]
    text = "\n".join(lines) + "\n"
    tomllib.loads(text)
    return text


@pytest.fixture
def scenario_file(tmp_path):
    def make(data: dict, name: str = "test") -> str:
        p = tmp_path / f"{name}.toml"
        p.write_text(toml_dump(data))
        return str(p)
    return make


@pytest.fixture
def sim_hal():
    opened = []

    def make(scenario: str, **options):
        config = load_board("boards/sim.toml")
        hal = build_hal(config.devices, config.path, options={"scenario": scenario, "speech": "text", **options})
        opened.append(hal)
        return hal, hal.extras["world"], config
    yield make
    for hal in opened:
        hal.close()


WALL_AHEAD = {   # a room with one wall 3 m ahead of the robot
    "name": "wall-ahead", "duration_s": 10,
    "robot": {"start": [0.0, 0.0]},
    "floor": {"texture": "carpet"},
    "walls": [{"points": [[3.0, -4.0], [3.0, 4.0]], "texture": "brick", "height_m": 3.0}],
    "speech": [{"at_s": 0.5, "text": "go"}],
}
