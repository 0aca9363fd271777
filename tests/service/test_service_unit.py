"""The unit file: its required directives (always), systemd-analyze (when it is installed),
and scripts/install-service into a scratch root (never the real system)."""
from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
UNIT = ROOT / "systemd/robotapp.service"


def directives(path: Path) -> dict[str, list[str]]:
    """Section.Key -> values (systemd allows a key many times)."""
    out: dict[str, list[str]] = {}
    section = ""
    for raw in path.read_text().splitlines():
        line = raw.strip()
        if not line or line[0] in "#;":
            continue
        if line.startswith("["):
            section = line.strip("[]")
            continue
        key, _, value = line.partition("=")
        out.setdefault(f"{section}.{key.strip()}", []).append(value.strip())
    return out


def test_unit_has_the_required_directives():
    d = directives(UNIT)
    one = {k: v[-1] for k, v in d.items()}
    assert one["Service.Type"] == "notify" and one["Service.NotifyAccess"] == "main"
    assert one["Service.Restart"] == "on-failure"
    assert re.fullmatch(r"\d+s", one["Service.WatchdogSec"])
    assert one["Service.User"] == "robotapp"
    for key in ("ProtectSystem",):
        assert one[f"Service.{key}"] == "strict"
    for key in ("ProtectHome", "PrivateTmp", "NoNewPrivileges", "PrivateNetwork", "ProtectKernelTunables",
                "ProtectKernelModules", "ProtectControlGroups", "RestrictSUIDSGID", "LockPersonality"):
        assert one[f"Service.{key}"] == "yes", key
    assert one["Service.CapabilityBoundingSet"] == "CAP_SYS_NICE"
    assert one["Service.RestrictAddressFamilies"] == "AF_UNIX"
    assert one["Service.IPAddressDeny"] == "any"
    assert d["Service.SystemCallFilter"][0] == "@system-service"
    assert int(one["Service.LimitRTPRIO"]) >= 1
    assert one["Service.StateDirectory"] == "robotapp"
    assert one["Service.DevicePolicy"] == "closed"
    allowed = sorted(v.split()[0] for v in d["Service.DeviceAllow"])
    assert allowed == sorted(["char-video4linux", "char-i2c", "char-ttyUSB", "char-ttyACM", "char-ttyAMA",
                              "char-ttyS", "char-alsa", "char-gpiochip"])
    # The loop asks for no more real-time priority than the unit permits.
    prio = re.search(r"--rt-priority (\d+)", one["Service.ExecStart"])
    assert prio and 1 <= int(prio.group(1)) <= int(one["Service.LimitRTPRIO"])
    assert "RestrictRealtime" not in one or one["Service.RestrictRealtime"] == "no"


def test_sysusers_and_udev_files():
    lines = [l.split() for l in (ROOT / "systemd/robotapp.sysusers").read_text().splitlines()
             if l.strip() and not l.startswith("#")]
    assert lines[0][:2] == ["u", "robotapp"]
    groups = {l[2] for l in lines if l[0] == "m" and l[1] == "robotapp"}
    assert {"video", "i2c", "dialout", "audio"} <= groups
    rules = (ROOT / "systemd/60-robotapp.rules").read_text()
    assert 'ATTRS{idVendor}=="0403", ATTRS{idProduct}=="6014", SYMLINK+="robot/u2d2"' in rules
    for name in ("robot/camera", "robot/gps"):
        assert f'SYMLINK+="{name}"' in rules
    for line in rules.splitlines():           # every rule line is KEY op "value", comma-separated
        if line.strip() and not line.startswith("#"):
            for part in line.split(", "):
                assert re.fullmatch(r'[A-Z_]+(\{[A-Za-z0-9_/]+\})?(==|\+=|=)"[^"]*"', part.strip()), part


needs_analyze = pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")


@needs_analyze
def test_systemd_analyze_security_exposure_at_most_1_5():
    r = subprocess.run(["systemd-analyze", "security", "--offline=yes", str(UNIT)],
                       capture_output=True, text=True)
    m = re.search(r"Overall exposure level for robotapp.service: (\d+\.\d+)", r.stdout)
    assert m, r.stdout + r.stderr
    assert float(m.group(1)) <= 1.5, r.stdout


@needs_analyze
def test_systemd_analyze_verify_is_silent(tmp_path):
    # ExecStart must exist for verify: point it at this checkout's robotapp, change nothing else.
    exe = shutil.which("robotapp") or str(Path(__import__("sys").executable).parent / "robotapp")
    text = UNIT.read_text()
    assert "/opt/robotapp/venv/bin/robotapp" in text
    unit = tmp_path / "robotapp.service"
    unit.write_text(text.replace("/opt/robotapp/venv/bin/robotapp", exe))
    r = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True, text=True)
    assert r.returncode == 0 and r.stderr == "", r.stderr


def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): (p.read_bytes() if not p.is_symlink() else str(p.readlink()).encode())
            for p in sorted(root.rglob("*")) if (p.is_file() or p.is_symlink()) and p.name != ".pwd.lock"}


def test_install_service_into_a_scratch_root_is_idempotent_and_uninstalls(tmp_path):
    root = tmp_path / "root"
    script = ROOT / "scripts/install-service"
    run = lambda *a: subprocess.run([str(script), "--root", str(root), "--no-venv", *a],
                                    capture_output=True, text=True)
    r = run()
    assert r.returncode == 2 and "give --board" in r.stderr          # nothing to run yet
    r = run("--board", str(ROOT / "boards/mock.toml"))
    assert r.returncode == 0, r.stderr
    first = _tree(root)
    assert first["etc/systemd/system/robotapp.service"] == UNIT.read_bytes()
    assert first["etc/robotapp/board.toml"] == (ROOT / "boards/mock.toml").read_bytes()
    assert "etc/udev/rules.d/60-robotapp.rules" in first and "etc/sysusers.d/robotapp.conf" in first
    if shutil.which("systemctl"):
        assert "etc/systemd/system/multi-user.target.wants/robotapp.service" in first
    if shutil.which("systemd-sysusers"):
        passwd = first["etc/passwd"].decode()
        assert re.search(r"^robotapp:x:\d+:\d+:", passwd, re.M)
        group = first["etc/group"].decode()
        for g in ("video", "i2c", "dialout", "audio"):
            assert re.search(rf"^{g}:x:\d+:(.*,)?robotapp(,|$)", group, re.M), g
    (root / "etc/robotapp/robotapp.env").write_text("ROBOTAPP_ARGS=--record /var/lib/robotapp/r/\n")
    r = run()                                                        # again, keeping the board
    assert r.returncode == 0, r.stderr
    second = _tree(root)
    assert second["etc/robotapp/robotapp.env"] == b"ROBOTAPP_ARGS=--record /var/lib/robotapp/r/\n"
    del first["etc/robotapp/robotapp.env"], second["etc/robotapp/robotapp.env"]
    assert second == first
    r = run("--uninstall")
    assert r.returncode == 0, r.stderr
    left = _tree(root)
    assert not any(k.startswith(("etc/systemd", "etc/udev", "etc/sysusers.d", "opt/")) for k in left)
    assert "etc/robotapp/board.toml" in left                          # the board is kept
