"""An NMEA 0183 GPS receiver on a pseudo-terminal: GGA + RMC once per epoch (1 Hz by default)
from its state, with checksums; modes for bad checksums, garbage bytes and silence.

    gps = NmeaFeeder(rate_hz=10)
    NmeaGps(NmeaGpsSettings(port=gps.port), ctx)
"""
from __future__ import annotations

import os
import random
import threading
import time
import tty

from hal.mock.emulators._pty import close_pty


def checksum(body: str) -> str:
    c = 0
    for ch in body.encode("ascii"):
        c ^= ch
    return f"{c:02X}"


def sentence(body: str) -> bytes:
    return f"${body}*{checksum(body)}\r\n".encode("ascii")


def _dm(value: float, is_lat: bool) -> tuple[str, str]:
    hemi = ("N" if value >= 0 else "S") if is_lat else ("E" if value >= 0 else "W")
    v = abs(value)
    deg = int(v)
    minutes = (v - deg) * 60
    return (f"{deg:02d}{minutes:07.4f}" if is_lat else f"{deg:03d}{minutes:07.4f}"), hemi


def gga(t: float, lat: float, lon: float, alt: float, quality: int, sats: int, hdop: float, talker: str = "GP") -> bytes:
    hh, mm, ss = time.gmtime(t)[3:6]
    la, ns = _dm(lat, True)
    lo, ew = _dm(lon, False)
    if quality == 0:
        la = ns = lo = ew = ""
    return sentence(f"{talker}GGA,{hh:02d}{mm:02d}{ss:02d}.00,{la},{ns},{lo},{ew},{quality},{sats:02d},"
                    f"{hdop:.1f},{alt:.1f},M,47.0,M,,")


def rmc(t: float, lat: float, lon: float, valid: bool, talker: str = "GP") -> bytes:
    g = time.gmtime(t)
    la, ns = _dm(lat, True)
    lo, ew = _dm(lon, False)
    return sentence(f"{talker}RMC,{g.tm_hour:02d}{g.tm_min:02d}{g.tm_sec:02d}.00,{'A' if valid else 'V'},{la},{ns},"
                    f"{lo},{ew},0.0,0.0,{g.tm_mday:02d}{g.tm_mon:02d}{g.tm_year % 100:02d},,,A")


class NmeaFeeder:
    def __init__(self, rate_hz: float = 10.0, seed: int = 0):
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)
        self.rate_hz = rate_hz
        self.lat_deg, self.lon_deg, self.alt_m = 48.1173, 11.5167, 545.4
        self.quality, self.satellites, self.hdop = 1, 8, 0.9
        self.mode = "good"          # good | bad_checksum | garbage | silent
        self.sent = 0
        self._rng = random.Random(seed)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="nmea-feeder", daemon=True)
        self._thread.start()

    def epoch(self) -> bytes:
        t = time.time()
        if self.mode == "silent":
            return b""
        if self.mode == "garbage":
            return bytes(self._rng.randrange(256) for _ in range(120))
        data = (gga(t, self.lat_deg, self.lon_deg, self.alt_m, self.quality, self.satellites, self.hdop)
                + rmc(t, self.lat_deg, self.lon_deg, self.quality > 0))
        if self.mode == "bad_checksum":   # each sentence with its checksum off by one
            out = b""
            for line in data.split(b"\r\n")[:-1]:
                body, _, cs = line.partition(b"*")
                out += body + b"*" + f"{(int(cs, 16) + 1) & 0xFF:02X}".encode() + b"\r\n"
            data = out
        return data

    def _run(self) -> None:
        while not self._stop.wait(1.0 / self.rate_hz):
            data = self.epoch()
            if data:
                try:
                    os.write(self._master, data)
                    self.sent += 1
                except OSError:
                    return

    def close(self) -> None:
        close_pty(self._stop, self._thread, (self._master, self._slave))
