"""Board files: every kind of error names the file, the key and what was expected."""
from __future__ import annotations

import pytest

from hal.errors import ConfigError
from robotapp.cli import main
from robotapp.config import load_board

GOOD = (open("boards/mock.toml").read())


def write(tmp_path, text: str):
    p = tmp_path / "board.toml"
    p.write_text(text)
    return p


def error_of(tmp_path, text: str) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        load_board(write(tmp_path, text))
    return info.value


def test_shipped_boards_load():
    for name in ("mock", "sim"):
        cfg = load_board(name)
        assert cfg.loop.rate_hz > 0
        assert cfg.settings("camera").width >= 16


def test_unknown_key_names_file_key_and_known_keys(tmp_path):
    err = error_of(tmp_path, GOOD.replace("track_width_m = 0.30", "track_width_m = 0.30\ntrack_widht_m = 0.3"))
    assert err.file.endswith("board.toml") and err.key == "drive.track_widht_m"
    assert "unknown key" in err.expected and "track_width_m" in err.expected


def test_wrong_type(tmp_path):
    err = error_of(tmp_path, GOOD.replace("width = 320", 'width = "320"'))
    assert err.key == "camera.width" and "integer" in err.expected and "'320'" in err.expected


def test_missing_required_device_section(tmp_path):
    err = error_of(tmp_path, GOOD.replace('[gyro]\ndriver = "mock"\n', ""))
    assert err.key == "[gyro]" and "missing" in err.expected


def test_optional_devices_may_be_omitted(tmp_path):
    text = GOOD.replace('[gps]\ndriver = "mock"\n', "").replace('[battery]\ndriver = "mock"\n', "")
    cfg = load_board(write(tmp_path, text))
    assert cfg.device("gps") is None and cfg.device("battery") is None


def test_missing_driver_key(tmp_path):
    err = error_of(tmp_path, GOOD.replace('[haptic]\ndriver = "mock"', "[haptic]"))
    assert err.key == "haptic.driver" and "missing" in err.expected


def test_unknown_driver_lists_the_known_ones(tmp_path):
    err = error_of(tmp_path, GOOD.replace('[cane]\ndriver = "mock"', '[cane]\ndriver = "mcp99999"'))
    assert err.key == "cane.driver" and "'mcp99999'" in err.expected and "mock" in err.expected


def test_impossible_value(tmp_path):
    err = error_of(tmp_path, GOOD.replace("wheel_radius_m = 0.05", "wheel_radius_m = -0.05"))
    assert err.key == "drive.wheel_radius_m" and "> 0" in err.expected


def test_cross_field_check(tmp_path):
    err = error_of(tmp_path, GOOD.replace("[guide]\nmax_speed_mps = 1.2", "[guide]\nmax_speed_mps = 0.1\nmin_speed_mps = 0.5"))
    assert err.key == "guide" and "min_speed_mps" in err.expected


def test_array_length(tmp_path):
    err = error_of(tmp_path, GOOD.replace("drift_px_per_frame = [0.5, 0.0]", "drift_px_per_frame = [0.5]"))
    assert err.key == "camera.drift_px_per_frame" and "2 values" in err.expected


def test_syntax_error_and_missing_file(tmp_path):
    err = error_of(tmp_path, GOOD + "\n[[[")
    assert err.key == "(syntax)"
    with pytest.raises(ConfigError) as info:
        load_board(tmp_path / "nope.toml")
    assert info.value.key == "(file)"


def test_unknown_section(tmp_path):
    err = error_of(tmp_path, GOOD + "\n[camrea]\ndriver = 'mock'\n")
    assert err.key == "camrea" and "unknown section" in err.expected


def test_check_cli_exit_codes(tmp_path, capsys):
    assert main(["check", "--board", "boards/mock.toml"]) == 0
    assert "camera: mock" in capsys.readouterr().out
    bad = write(tmp_path, GOOD.replace("fps = 30", "fps = -1"))
    assert main(["check", "--board", str(bad)]) == 2
    assert "camera.fps" in capsys.readouterr().err
