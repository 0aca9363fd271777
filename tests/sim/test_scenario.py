"""Scenario files: every shipped one loads; mistakes are ConfigErrors naming the file and key."""
from __future__ import annotations

import pytest

from hal.errors import ConfigError
from hal.sim.geometry import build
from hal.sim.scenario import load_scenario, parse_fault_arg, parse_scenario, shipped
from hal.sim.world import World

SHIPPED = {"doorway", "open-space-person", "two-obstacles", "corridor", "curve-corridor", "crossing", "sidewalk",
           "terrain", "terrain-forward",   # terrain-forward: the forward camera on the rig (issue 6)
           "side-door", "crate-gap"}        # layouts of the project's own, unlike the papers' (issue 5)


def test_the_eight_scenarios_ship_and_build():
    # the eight of the issue and the project's own, plus the soak benchmark's hall (which has
    # no goal: it never ends)
    assert set(shipped()) == SHIPPED | {"soak-hall"}
    for name in shipped():
        sc = load_scenario(name)
        geom = build(sc)
        assert len(geom.p0) > 0 and (sc.success is not None or name == "soak-hall"), name
        World(sc, 0, 1_000_000_000)      # the robot and the user start clear of everything


@pytest.mark.parametrize("data, key", [
    ({"walls": [{"points": [[0, 0], [1, 0]], "hieght_m": 2}]}, "walls[0].hieght_m"),
    ({"floor": {"texture": "lava"}}, "floor.texture"),
    ({"walls": [{"points": [[0, 0]]}]}, "walls[0]"),
    ({"boxes": [{"center": [1, 1], "size": [0.5, -1]}]}, "boxes[0].size[1]"),
    ({"people": [{"waypoints": [[0, 0, 1, 2]]}]}, "people[0]"),
    ({"faults": [{"kind": "camera-melt", "at_s": 1}]}, "faults[0].kind"),
    ({"user": {"extension_min_m": 0.2, "extension_max_m": 0.1}}, "user"),
    ({"success": {"center": [1, 1]}}, "success"),
    ({"duration_s": "long"}, "duration_s"),
])
def test_errors_name_the_key(data, key):
    with pytest.raises(ConfigError) as err:
        parse_scenario(data, "bad.toml")
    assert err.value.file == "bad.toml" and err.value.key == key


def test_a_doorway_must_sit_on_a_wall():
    sc = parse_scenario({"walls": [{"points": [[0, -2], [0, 2]]}], "doorways": [{"at": [1.5, 0]}]}, "d.toml")
    with pytest.raises(ConfigError) as err:
        build(sc)
    assert err.value.key == "doorways[0].at"


def test_the_user_must_start_clear(scenario_file):
    sc = parse_scenario({"walls": [{"points": [[-1.0, -2], [-1.0, 2]], "name": "back"}]}, "u.toml")
    with pytest.raises(ConfigError) as err:
        World(sc, 0, 0)
    assert err.value.key == "robot.start" and "user" in str(err.value) and "wall:back" in str(err.value)


def test_syntax_and_unknown_names(tmp_path):
    with pytest.raises(ConfigError) as err:
        load_scenario("no-such-scenario")
    assert "doorway" in str(err.value)
    bad = tmp_path / "broken.toml"
    bad.write_text("walls = [")
    with pytest.raises(ConfigError) as err:
        load_scenario(str(bad))
    assert err.value.key == "(syntax)" and err.value.file == str(bad)


def test_fault_arguments():
    f = parse_fault_arg("camera-freeze@5:2.5")
    assert (f.kind, f.at_s, f.duration_s) == ("camera-freeze", 5.0, 2.5)
    assert parse_fault_arg("slip@3").duration_s == 2.0
    for bad in ("camera-freeze", "bogus@1", "slip@x", "slip@-1"):
        with pytest.raises(ConfigError):
            parse_fault_arg(bad)
