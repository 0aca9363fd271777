"""Garbage in, DeviceBadData (or a counted, dropped line) out: the Dynamixel status parser
(the SDK's, behind the backend's mapping) and the NMEA parser."""
from __future__ import annotations

from hypothesis import given, settings, strategies as st

from hal.errors import DeviceBadData, DeviceTimeout
from hal.linux.dynamixel import DynamixelBus
from hal.linux.nmea_gps import NmeaParser
from hal.mock.emulators.dynamixel import InMemoryPort, status_packet
from hal.mock.emulators.nmea import gga, sentence


def _bus(reply: bytes) -> DynamixelBus:
    return DynamixelBus("drive", InMemoryPort(reply), (1, 2))


@settings(max_examples=300, deadline=None)
@given(st.binary(min_size=1, max_size=200))
def test_dynamixel_garbage_is_bad_data(reply):
    try:
        _bus(reply).read_present()
    except DeviceBadData:
        return
    raise AssertionError("garbage parsed as a sync read answer")


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 252), st.integers(0, 255), st.binary(max_size=12)), min_size=0, max_size=3),
       st.binary(max_size=8))
def test_dynamixel_wellformed_wrong_packets_are_bad_data(packets, tail):
    # valid CRCs, wrong ids / lengths / error bytes: the backend accepts only a correct answer
    reply = b"".join(status_packet(i, e, p) for i, e, p in packets) + tail
    try:
        out = _bus(reply).read_present()
    except (DeviceBadData, DeviceTimeout):
        return
    assert set(out) == {1, 2}
    assert all(len(p) == 8 for i, e, p in packets if i in (1, 2))


def test_dynamixel_correct_answer_parses():
    reply = status_packet(1, 0, (100).to_bytes(4, "little", signed=True) + (-5).to_bytes(4, "little", signed=True)) + \
        status_packet(2, 0x80, (-7).to_bytes(4, "little", signed=True) + (9).to_bytes(4, "little", signed=True))
    bus = _bus(reply)
    assert bus.read_present() == {1: (100, -5), 2: (-7, 9)}
    assert bus.alert_ids == set()      # the SDK's group read drops the error byte: status reads catch ALERT


@settings(max_examples=400, deadline=None)
@given(st.one_of(st.binary(max_size=200),
                 st.text(max_size=120).map(lambda t: ("$" + t).encode("utf-8", "replace")),
                 st.text(alphabet="GPAM0123456789.,NSEW*-", max_size=90).map(lambda t: sentence(t).strip())))
def test_nmea_garbage_never_raises(line):
    p = NmeaParser()
    p.feed(line)
    assert p.good + p.bad == 1


def test_nmea_good_and_bad_checksum():
    p = NmeaParser()
    good = gga(0, 47.5, -8.25, 400.0, 1, 9, 1.1).strip()
    lat, lon, alt, hdop, quality, sats = p.feed(good)
    assert abs(lat - 47.5) < 1e-6 and abs(lon + 8.25) < 1e-6 and (alt, hdop, quality, sats) == (400.0, 1.1, 1, 9)
    bad = good[:-2] + (b"00" if good[-2:] != b"00" else b"01")
    assert p.feed(bad) is None and p.bad == 1
