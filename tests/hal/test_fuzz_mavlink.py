"""Garbage on the MAVLink link (issue 10): the pymavlink rover backend against line noise,
truncated and corrupted frames, well-formed frames with out-of-range or NaN values, frames
from other systems, unknown message ids and a flood. Never an uncaught exception: each frame
is taken or counted as dropped, each read is a sample or a DeviceError, and the autopilot
receives no drive target but the app's."""
from __future__ import annotations

import math
import socket
import struct
import time

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from hal.board import BuildContext
from hal.clocks import MonotonicClock
from hal.errors import DeviceBadData, DeviceDisconnected, DeviceError
from hal.linux.mavlink import (MAX_BACKLOG_BYTES, MavlinkBattery, MavlinkBatterySettings, MavlinkDrive,
                               MavlinkDriveSettings, MavlinkGps, MavlinkGpsSettings, MavlinkGyro,
                               MavlinkGyroSettings, mavutil_v2)
from hal.mock.emulators.autopilot import FakeAutopilot, free_udp_port

APP_CMD = (0.3, 0.1)            # (m/s, rad/s): the only motion the app ever asks for here
SENTINEL_M = 4321.0             # a wheel distance only injected frames carry
FUZZ = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
m = mavutil_v2().mavlink


def _wait(cond, what, timeout_s=3.0):
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(what)
        time.sleep(0.005)


class Link:
    """A fake autopilot and all four devices on one link, plus a foreign UDP sender."""

    def __init__(self, heartbeat_timeout_s=5.0, **link):
        port = free_udp_port()
        self.ap = FakeAutopilot(port, rate_hz=100.0, heartbeat_hz=20.0)
        self.ctx = BuildContext("t", clock=MonotonicClock())
        conn = dict(connection=f"udpin:127.0.0.1:{port}", heartbeat_timeout_s=heartbeat_timeout_s, **link)
        self.drive = MavlinkDrive(MavlinkDriveSettings(**conn), self.ctx)
        self.gyro = MavlinkGyro(MavlinkGyroSettings(**conn), self.ctx)
        self.gps = MavlinkGps(MavlinkGpsSettings(**conn), self.ctx)
        self.battery = MavlinkBattery(MavlinkBatterySettings(**conn), self.ctx)
        self.link = self.drive.link
        self.port = port
        self.rogue = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def close(self):
        for d in (self.battery, self.gps, self.gyro, self.drive):
            d.close()
        self.ap.close()
        self.rogue.close()

    def send_foreign(self, data: bytes) -> None:
        if data:
            self.rogue.sendto(data, ("127.0.0.1", self.port))

    def rejected(self) -> int:
        c = self.link.counts
        return c["bad"] + c["unknown"] + c["foreign"] + c["overflow"]

    def seq(self, kind="WHEEL_DISTANCE") -> int:
        got = self.link.get(kind)
        return 0 if got is None else got[1]

    def settle(self):
        """The parser is back in step: fresh autopilot frames arrive again."""
        s0 = self.seq()
        _wait(lambda: self.seq() >= s0 + 3, "the link did not recover after bad input")

    def read_all(self):
        """Every read is a sample, None or a DeviceError; a sample's values are finite."""
        out = {}
        for name, fn in (("encoders", self.drive.read_encoders), ("gyro", self.gyro.read),
                         ("attitude", self.gyro.attitude), ("gps", self.gps.read), ("battery", self.battery.read)):
            try:
                out[name] = fn()
            except DeviceError as exc:
                out[name] = exc
        enc = out["encoders"]
        if enc is not None and not isinstance(enc, DeviceError):
            assert all(math.isfinite(x) for x in (enc.left_rad, enc.right_rad, enc.left_rps, enc.right_rps))
        att = out["attitude"]
        if att is not None and not isinstance(att, DeviceError):
            assert all(math.isfinite(a) for a in att)
        return out

    def command(self):
        self.drive.set_velocity(*APP_CMD)

    def targets_since(self, n0: int) -> list:
        return list(self.ap.targets[n0:]) if len(self.ap.targets) >= n0 else list(self.ap.targets)

    def assert_only_app_targets(self, n0: int, rejected0: int):
        for v, w in self.targets_since(n0):
            assert (v, w) == pytest.approx(APP_CMD, abs=1e-6) or (v, w) == (0.0, 0.0), (v, w)
        assert self.ap.rejected[rejected0:] == [], self.ap.rejected[rejected0:]


@pytest.fixture(scope="module")
def rig():
    r = Link()
    r.command()
    _wait(lambda: r.ap.targets, "a first target")
    yield r
    r.close()


def _frame(enc, msg) -> bytes:
    return bytes(msg.pack(enc))


def _unknown_frame(msgid: int, payload: bytes, system=1, component=1, seq=0) -> bytes:
    header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq, system, component,
                         msgid & 0xFFFF, msgid >> 16)
    return header + payload + b"\x00\x00"     # pymavlink has no CRC extra for an unknown id


def _fuzz_step(rig, inject):
    """Command, inject, recover, read; assert nothing but the app's targets went out."""
    rig.command()
    n0, rej0 = len(rig.ap.targets), len(rig.ap.rejected)
    before = rig.rejected()
    inject()
    rig.settle()
    out = rig.read_all()
    rig.command()
    rig.assert_only_app_targets(n0, rej0)
    assert rig.link._thread.is_alive()
    return before, out


# ------------------------------------------------------------------ noise, truncation, corruption

@FUZZ
@given(st.binary(min_size=1, max_size=300))
def test_line_noise_is_counted_and_the_link_recovers(rig, data):
    before, _ = _fuzz_step(rig, lambda: rig.ap.inject(data))
    assert rig.rejected() > before


def _wheel(enc, dist):
    return _frame(enc, enc.wheel_distance_encode(123, 2, [dist, dist] + [0.0] * 14))


@FUZZ
@given(st.sampled_from(["wheel", "imu", "gps", "battery", "heartbeat"]), st.data())
def test_truncated_or_corrupted_frames_are_dropped(rig, kind, data):
    enc = rig.ap.encoder()
    frame = {"wheel": lambda: _wheel(enc, SENTINEL_M),
             "imu": lambda: _frame(enc, enc.scaled_imu_encode(1, 0, 0, 0, 31000, 31000, 31000, 0, 0, 0)),
             "gps": lambda: _frame(enc, enc.gps_raw_int_encode(1, 3, 10, 10, 0, 100, 100, 0, 0, 10)),
             "battery": lambda: _frame(enc, enc.sys_status_encode(0, 0, 0, 0, 4321, 1, 1, 0, 0, 0, 0, 0, 0)),
             "heartbeat": lambda: _frame(enc, enc.heartbeat_encode(m.MAV_TYPE_GROUND_ROVER,
                                                                   m.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0))}[kind]()
    cut = data.draw(st.integers(1, len(frame)), label="keep bytes")
    flips = data.draw(st.lists(st.tuples(st.integers(0, len(frame) - 1), st.integers(1, 255)), max_size=3),
                      label="xor bytes")
    bad = bytearray(frame)
    for i, x in flips:
        bad[i] ^= x
    bad = bytes(bad[:cut])
    if bad == frame:                      # nothing was spoiled: the frame is valid (and the ap's own)
        bad = frame[:-1]
    _, out = _fuzz_step(rig, lambda: rig.ap.inject(bad))
    enc_sample = out["encoders"]
    if enc_sample is not None and not isinstance(enc_sample, DeviceError):
        r = rig.drive.settings.wheel_radius_m
        assert enc_sample.left_rad != pytest.approx(SENTINEL_M / r)


# ------------------------------------------------------------------ valid frames, bad values

def _float(**kw):
    return st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32, **kw),
                     st.sampled_from([math.nan, math.inf, -math.inf, 1e30, -1e30]))


@FUZZ
@given(st.data())
def test_valid_frames_with_bad_values_are_bad_data_or_sane(rig, data):
    """The autopilot's own, CRC-correct frames with any field value: the device raises
    DeviceBadData or returns a sample whose values are finite and in range."""
    enc = rig.ap.encoder()
    kind = data.draw(st.sampled_from(["WHEEL_DISTANCE", "ATTITUDE", "GPS_RAW_INT", "SYS_STATUS", "SCALED_IMU"]))
    i16, i32 = st.integers(-2**15, 2**15 - 1), st.integers(-2**31, 2**31 - 1)
    if kind == "WHEEL_DISTANCE":
        dist = data.draw(st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=16, max_size=16))
        msg = enc.wheel_distance_encode(data.draw(st.integers(0, 2**63)), data.draw(st.integers(0, 255)), dist)
    elif kind == "ATTITUDE":
        msg = enc.attitude_encode(1, *(data.draw(_float()) for _ in range(6)))
    elif kind == "GPS_RAW_INT":
        msg = enc.gps_raw_int_encode(1, data.draw(st.integers(0, 255)), data.draw(i32), data.draw(i32),
                                     data.draw(i32), data.draw(st.integers(0, 65535)), 65535, 0, 65535,
                                     data.draw(st.integers(0, 255)))
    elif kind == "SYS_STATUS":
        msg = enc.sys_status_encode(0, 0, 0, 0, data.draw(st.integers(0, 65535)), data.draw(i16),
                                    data.draw(st.integers(-128, 127)), 0, 0, 0, 0, 0, 0)
    else:
        msg = enc.scaled_imu_encode(1, *(data.draw(i16) for _ in range(9)))
    rig.ap.silence()                      # the fake's next message of this kind must not overwrite ours
    try:
        s0 = rig.seq(kind)
        rig.ap.inject(_frame(enc, msg))
        _wait(lambda: rig.seq(kind) > s0, f"the injected {kind} was not taken")
        out = rig.read_all()
    finally:
        rig.ap.silence(False)
    for name, got in out.items():
        assert got is None or not isinstance(got, DeviceError) or isinstance(got, DeviceBadData), (name, got)
    gps = out["gps"]
    if gps is not None and not isinstance(gps, DeviceError):
        assert -90 <= gps.lat_deg <= 90 and -180 <= gps.lon_deg <= 180
    bat = out["battery"]
    if bat is not None and not isinstance(bat, DeviceError):
        assert 0.0 <= bat.fraction <= 1.0 and math.isfinite(bat.voltage_v)
    rig.settle()


def test_a_non_finite_command_stops_and_is_bad_data(rig):
    n0, rej0 = len(rig.ap.targets), len(rig.ap.rejected)
    with pytest.raises(DeviceBadData, match="non-finite"):
        rig.drive.set_velocity(math.nan, 0.0)
    _wait(lambda: (0.0, 0.0) in rig.targets_since(n0), "zero speed after the bad command")
    assert rig.ap.rejected[rej0:] == []               # no NaN target reached the autopilot
    rig.command()


# ------------------------------------------------------------------ other systems, unknown ids

@FUZZ
@given(st.integers(0, 255), st.integers(0, 255), st.sampled_from(["heartbeat", "wheel", "ack", "gcs-heartbeat"]),
       st.booleans())
def test_frames_from_other_systems_are_counted_and_change_nothing(rig, system, component, kind, in_band):
    if (system, component) == rig.link.locked:
        component = (component + 1) % 256
    enc = rig.ap.encoder(system, component)
    frame = {"heartbeat": lambda: _frame(enc, enc.heartbeat_encode(m.MAV_TYPE_GROUND_ROVER,
                                                                   m.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0)),
             "gcs-heartbeat": lambda: _frame(enc, enc.heartbeat_encode(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, 0)),
             "wheel": lambda: _wheel(enc, SENTINEL_M),
             "ack": lambda: _frame(enc, enc.command_ack_encode(m.MAV_CMD_DO_SET_MODE, m.MAV_RESULT_ACCEPTED))}[kind]()
    locked, target = rig.link.locked, rig.link.target
    before = rig.link.counts["foreign"]
    _, out = _fuzz_step(rig, lambda: (rig.ap.inject if in_band else rig.send_foreign)(frame))
    assert rig.link.counts["foreign"] > before
    assert (rig.link.locked, rig.link.target) == (locked, target)
    assert not isinstance(out["encoders"], DeviceError)
    assert out["encoders"].left_rad != pytest.approx(SENTINEL_M / rig.drive.settings.wheel_radius_m)
    if system not in (locked[0], rig.link.mav.sysid):      # pymavlink forgets a foreign system
        assert system not in rig.link.mav.sysid_state


@FUZZ
@given(st.integers(0, 2**24 - 1).filter(lambda i: i not in m.mavlink_map), st.binary(max_size=255),
       st.integers(0, 255))
def test_unknown_message_ids_are_counted_not_kept(rig, msgid, payload, system):
    before = rig.link.counts["unknown"]
    _fuzz_step(rig, lambda: rig.ap.inject(_unknown_frame(msgid, payload, system)))
    assert rig.link.counts["unknown"] > before
    assert not any(k.startswith("UNKNOWN_") for k in rig.link.latest)
    for state in rig.link.mav.sysid_state.values():
        assert not any(k.startswith("UNKNOWN_") for k in state.messages)


# ------------------------------------------------------------------ a flood

def test_a_flood_is_bounded_and_the_link_recovers(rig):
    """Thousands of foreign heartbeats, unknown ids, foreign wheel distances and noise, some as
    datagrams of hundreds of frames: memory stays bounded and the robot's data stays its own."""
    rig.command()
    n0, rej0 = len(rig.ap.targets), len(rig.ap.rejected)
    before = rig.rejected()
    frames = []
    for i in range(3000):
        system = 2 + i % 250
        enc = rig.ap.encoder(system, i % 7)
        frames.append(_frame(enc, enc.heartbeat_encode(m.MAV_TYPE_GROUND_ROVER, m.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0)))
        frames.append(_wheel(enc, SENTINEL_M))
        frames.append(_unknown_frame(20_000 + i, bytes(8), system))
        frames.append(bytes([0x55, 0xFD, i % 256, 0x00]))
    for f in frames[:6000]:
        rig.send_foreign(f)
    big = b"".join(frames[6000:])
    for k in range(0, len(big), 8000):                 # datagrams of ~300 frames each
        rig.ap.inject(big[k:k + 8000])
    rig.settle()
    out = rig.read_all()
    rig.command()
    rig.assert_only_app_targets(n0, rej0)
    assert rig.rejected() > before
    assert rig.link._thread.is_alive()
    assert out["encoders"].left_rad != pytest.approx(SENTINEL_M / rig.drive.settings.wheel_radius_m)
    mav = rig.link.mav
    assert mav.mav.buf_len() <= MAX_BACKLOG_BYTES + 65_536          # at most one datagram beyond the bound
    assert len(mav.sysid_state) <= 3, sorted(mav.sysid_state)        # ours, pymavlink's, its initial 0
    assert len(mav.last_seq) <= 3 and len(mav.param_state) <= 2
    assert set(rig.link.latest) <= set(m.mavlink_map[i].msgname for i in m.mavlink_map)


# ------------------------------------------------------------------ heartbeats that are not the autopilot's

def test_spoofed_heartbeats_do_not_keep_a_dead_link_alive():
    r = Link(heartbeat_timeout_s=0.5)
    try:
        r.command()
        spoofers = [r.ap.encoder(7, 1), r.ap.encoder(1, 42)]       # another vehicle; another component
        r.ap.silence()
        t_end = time.monotonic() + 2.0
        lost = None
        while time.monotonic() < t_end and lost is None:
            for enc in spoofers:
                r.send_foreign(_frame(enc, enc.heartbeat_encode(m.MAV_TYPE_GROUND_ROVER,
                                                                m.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0)))
            try:
                r.drive.set_velocity(*APP_CMD)
            except DeviceDisconnected as exc:
                lost = exc
            time.sleep(0.02)
        assert lost is not None and "heartbeat lost" in str(lost)
        assert r.link.counts["foreign"] > 0 and r.link.locked == (1, 1)
        r.ap.silence(False)
        _wait(lambda: _no_error(r.drive.read_encoders), "the link back with the real heartbeat")
    finally:
        r.close()


def _no_error(fn) -> bool:
    try:
        fn()
        return True
    except DeviceError:
        return False


def test_configured_autopilot_system_ignores_an_earlier_vehicle():
    """Another vehicle heard first is not taken for the autopilot when autopilot_system is set."""
    port = free_udp_port()
    rogue = FakeAutopilot(port, heartbeat_hz=20.0, system=9)
    ap = None
    try:
        ap = FakeAutopilot(port, heartbeat_hz=20.0, system=1)
        gyro = MavlinkGyro(MavlinkGyroSettings(connection=f"udpin:127.0.0.1:{port}", autopilot_system=1),
                           BuildContext("t", clock=MonotonicClock()))
        try:
            assert gyro.link.locked == (1, 1) and gyro.link.target == (1, 1)
            _wait(lambda: gyro.link.counts["foreign"] > 0, "the other vehicle's frames counted")
        finally:
            gyro.close()
    finally:
        rogue.close()
        if ap is not None:
            ap.close()
