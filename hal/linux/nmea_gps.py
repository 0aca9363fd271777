"""GPS: an NMEA 0183 receiver on a serial port (pyserial), parsed with pynmeagps.

A reader thread reads lines, checks each checksum, and keeps the newest fix from GGA (position,
fix quality, satellites, HDOP) confirmed by RMC status 'A'. Bad sentences are counted and
dropped; a port that is silent for silence_timeout_s (DeviceTimeout) or that sends more bad
than good lines over the last window (DeviceBadData) is a fault, and the port is reopened
with backoff. A dropped fix (quality 0 or RMC 'V') makes read() return None.
"""
from __future__ import annotations

import collections
import logging
import math
import threading
from dataclasses import dataclass

from hal.errors import DeviceBadData, DeviceDisconnected, DeviceTimeout
from hal.interfaces import GpsFix
from hal.backoff import Backoff
from hal.linux._common import Newest
from hal.schema import setting
from hal.settings import GpsSettings

log = logging.getLogger("hal.linux.nmea_gps")


@dataclass(frozen=True)
class NmeaGpsSettings(GpsSettings):
    port: str = setting("/dev/ttyACM0", doc="serial device or a pyserial URL (loop://, socket://)")
    baud_rate: int = setting(9600, ge=1200, le=921600)
    silence_timeout_s: float = setting(3.0, gt=0, doc="no valid sentence for this long: a fault")
    bad_window: int = setting(20, ge=4, le=1000, doc="lines over which the bad fraction is judged")
    max_bad_fraction: float = setting(0.5, gt=0, le=1)
    max_line_bytes: int = setting(164, ge=82, doc="NMEA says 82; longer is garbage")


class NmeaParser:
    """Lines in, fixes out. Never raises: a bad line is counted and dropped."""

    def __init__(self, max_line_bytes: int = 164, window: int = 20):
        from pynmeagps import NMEAReader
        self._reader = NMEAReader
        self.max_line_bytes = max_line_bytes
        self.good = 0
        self.bad = 0
        self.recent: collections.deque = collections.deque(maxlen=window)   # True = good
        self.rmc_valid = True
        self.last_gga = None

    def feed(self, line: bytes):
        """A GpsFix-like tuple (lat, lon, alt, hdop, quality, sats) or None, per line."""
        ok, fix = self._parse(line)
        self.recent.append(ok)
        if ok:
            self.good += 1
        else:
            self.bad += 1
        return fix

    def bad_fraction(self) -> float:
        return 0.0 if not self.recent else self.recent.count(False) / len(self.recent)

    def _parse(self, line: bytes):
        line = line.strip()
        if not line:
            return True, None
        if len(line) > self.max_line_bytes or not line.startswith(b"$") or b"*" not in line:
            return False, None
        try:
            msg = self._reader.parse(line + b"\r\n", validate=1)   # VALCKSUM: checksum must match
        except Exception:  # NMEAParseError, NMEATypeError, ValueError...: garbage of any kind
            return False, None
        if msg is None:
            return False, None
        ident = getattr(msg, "msgID", "")
        try:
            if ident == "RMC":
                self.rmc_valid = getattr(msg, "status", "V") == "A"
                return True, None
            if ident != "GGA":
                return True, None
            quality = int(msg.quality or 0)
            if quality == 0 or not self.rmc_valid:
                self.last_gga = None
                return True, None
            lat, lon = float(msg.lat), float(msg.lon)
            if not (-90 <= lat <= 90 and -180 <= lon <= 180):
                return False, None
            alt = float(msg.alt) if msg.alt != "" else 0.0
            hdop = float(msg.HDOP) if msg.HDOP != "" else math.nan
            sats = int(msg.numSV or 0)
        except (TypeError, ValueError, AttributeError):
            return False, None
        self.last_gga = (lat, lon, alt, hdop, quality, sats)
        return True, self.last_gga


class NmeaGps:
    role = "gps"

    def __init__(self, settings: NmeaGpsSettings, ctx):
        self.settings = settings
        self.clock = ctx.clock
        self.parser = NmeaParser(settings.max_line_bytes, settings.bad_window)
        self._slot = Newest()
        self._seq = 0
        self._last_good_ns = self.clock.now_ns()
        self._port = self._open()                # a missing port at start is an error at start
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="nmea-gps", daemon=True)
        self._thread.start()

    def _open(self):
        import serial
        try:
            return serial.serial_for_url(self.settings.port, baudrate=self.settings.baud_rate, timeout=0.1)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise DeviceDisconnected(self.role, f"cannot open {self.settings.port}: {exc}") from exc

    def handle_line(self, line: bytes) -> None:
        """Parse one line and publish what it means (the reader thread calls this)."""
        fix = self.parser.feed(line)
        now = self.clock.now_ns()
        if self.parser.recent and self.parser.recent[-1] and line.strip():
            self._last_good_ns = now
        if fix is not None:
            self._seq += 1
            self._slot.put(GpsFix(now, self._seq, *fix))
        elif self.parser.last_gga is None and self.parser.recent and self.parser.recent[-1]:
            self._slot.put(None)              # a valid sentence saying: no fix
        if len(self.parser.recent) >= self.parser.recent.maxlen and self.parser.bad_fraction() > self.settings.max_bad_fraction:
            self._slot.fail(DeviceBadData(self.role, f"{self.settings.port}: {self.parser.bad_fraction():.0%} of the last "
                                                     f"{len(self.parser.recent)} lines garbled (wrong baud rate?)"))

    def _run(self) -> None:
        import serial
        backoff = Backoff()
        buf = bytearray()
        while not self._stop.is_set():
            if self._port is None:
                if self._stop.wait(backoff.failed()):
                    return
                try:
                    self._port = self._open()
                    self._last_good_ns = self.clock.now_ns()
                    buf.clear()
                except DeviceDisconnected as exc:
                    self._slot.fail(exc)
                    continue
            try:
                chunk = self._port.read(256)
            except (serial.SerialException, OSError) as exc:
                self._slot.fail(DeviceDisconnected(self.role, f"{self.settings.port}: {exc}"))
                self._reopen()
                continue
            buf += chunk
            while True:
                nl = buf.find(b"\n")
                if nl < 0:
                    if len(buf) > 4 * self.settings.max_line_bytes:   # no line end in a flood of bytes
                        self.handle_line(bytes(buf))
                        buf.clear()
                    break
                line, buf = bytes(buf[:nl]), buf[nl + 1:]
                self.handle_line(line)
            if self.clock.now_ns() - self._last_good_ns > self.settings.silence_timeout_s * 1e9:
                self._slot.fail(DeviceTimeout(self.role, f"{self.settings.port}: no valid NMEA for "
                                                         f"{self.settings.silence_timeout_s:g} s"))
                self._reopen()
            else:
                backoff.reset()

    def _reopen(self) -> None:
        try:
            self._port.close()
        except Exception:
            pass  # the port is gone already
        self._port = None

    def read(self) -> GpsFix | None:
        return self._slot.get()

    def probe(self) -> dict:
        fix, err = self._slot.peek()
        return {"port": self.settings.port, "good_sentences": self.parser.good, "bad_sentences": self.parser.bad,
                "fix": None if fix is None else {"lat_deg": fix.lat_deg, "lon_deg": fix.lon_deg, "quality": fix.fix_quality,
                                                 "satellites": fix.satellites, "hdop": fix.hdop},
                "error": None if err is None else str(err)}

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        if self._port is not None:
            self._reopen()
