"""Vibration motor: TI DRV2605L haptic driver over I2C, for an ERM motor.

Intensities use real-time playback (MODE 5, RTP_INPUT 0x02, unsigned). Patterns with an
entry in `library_patterns` play from the chip's ERM library through the waveform
sequencer (WAV_FRM_SEQ1..8, then GO) with no host timing at all; other patterns play their
own intensity steps in RTP mode from a worker thread on the HAL clock.
"""
from __future__ import annotations

import threading
from dataclasses import dataclass

from hal.errors import DeviceBadData
from hal.interfaces import HapticPattern
from hal.linux._common import I2CDevice
from hal.linux._haptic import PatternPlayer
from hal.schema import setting
from hal.settings import HapticSettings

# Register map, MODE values and bits as in the TI DRV2605L datasheet (SLOS854) register map,
# checked against Linux drivers/input/misc/drv260x.c and Adafruit_DRV2605.h: WAV_FRM_SEQ1..8
# are 0x04-0x0B, GO 0x0C; CONTROL3 bit 5 ERM_OPEN_LOOP, bit 3 DATA_FORMAT_RTP (1 = unsigned).
STATUS, MODE, RTP_INPUT, LIBRARY_SEL, WAV_FRM_SEQ1, GO = 0x00, 0x01, 0x02, 0x03, 0x04, 0x0C
RATED_VOLTAGE, OD_CLAMP, FEEDBACK, CONTROL3 = 0x16, 0x17, 0x1A, 0x1D
MODE_INTERNAL_TRIGGER, MODE_RTP, STANDBY = 0, 5, 0x40
DEVICE_IDS = {3: "DRV2605", 4: "DRV2604", 6: "DRV2604L", 7: "DRV2605L"}   # STATUS bits 7..5
LRA_LIBRARY = 6          # LIBRARY_SEL 1-5 = TS2200 ERM libraries A-E, 6 = LRA, 7 = ERM library F


def parse_sequence(text: str) -> list[int]:
    """'12,w250,12' -> sequencer slots: effect ids 1..123, 'wNNN' a wait of NNN ms (10 ms steps)."""
    slots = []
    for item in text.split(","):
        item = item.strip()
        if item.startswith("w"):
            ms = int(item[1:])
            if not 10 <= ms <= 1270:
                raise ValueError(f"wait {ms} ms: the sequencer waits 10..1270 ms")
            slots.append(0x80 | round(ms / 10))
        else:
            eid = int(item)
            if not 1 <= eid <= 123:
                raise ValueError(f"effect {eid}: library effects are 1..123")
            slots.append(eid)
    if not 1 <= len(slots) <= 8:
        raise ValueError(f"{text!r}: the sequencer holds 1..8 slots")
    return slots


@dataclass(frozen=True)
class Drv2605lSettings(HapticSettings):
    bus: int = setting(1, ge=0)
    address: int = setting(0x5A, ge=0x5A, le=0x5A, doc="fixed by the chip")
    library: int = setting(1, ge=1, le=7,
                           doc="ERM library 1..5 (A..E) or 7 (F), not 6 (LRA): match the motor's rise time")
    rated_voltage_v: float = setting(3.0, gt=0, le=5.6, doc="the ERM motor's rated voltage")
    overdrive_clamp_v: float = setting(3.3, gt=0, le=5.6)
    # pattern name = sequencer slots. Effect ids from the DRV2605L datasheet's "Waveform
    # Library Effects List" (section 11.2; the same numbering in the drv2605 crate's Effect
    # enum and the Adafruit_DRV2605 examples): 1 Strong Click 100%, 10 Double Click 100%,
    # 12 Triple Click 100%, 15 750 ms Alert 100%.
    # Patterns not named here play their own steps in RTP mode.
    library_patterns: tuple[str, ...] = setting(("ack=1", "turn=10", "fault=12,w250,12", "stop=15"))

    def __post_init__(self):
        if self.library == LRA_LIBRARY:
            raise ValueError("library: 6 is the LRA library; this backend drives an ERM motor (use 1..5 or 7)")
        for entry in self.library_patterns:
            name, eq, seq = entry.partition("=")
            if not eq or not name:
                raise ValueError(f"library_patterns: expected 'name=ids', got {entry!r}")
            try:
                parse_sequence(seq)
            except ValueError as exc:
                raise ValueError(f"library_patterns: {name}: {exc}") from None


class Drv2605lHaptic:
    role = "haptic"

    def __init__(self, settings: Drv2605lSettings, ctx):
        self.settings = settings
        self.clock = ctx.clock
        self._lock = threading.Lock()
        self._dev = I2CDevice(self.role, settings.bus, settings.address)
        self._library = {e.partition("=")[0]: parse_sequence(e.partition("=")[2]) for e in settings.library_patterns}
        self._mode = None
        try:
            self.identity = self._setup()
        except BaseException:
            self._dev.close()
            raise
        self._player = PatternPlayer(ctx.clock, self._rtp)

    def _setup(self) -> str:
        s, dev = self.settings, self._dev
        dev.write_u8(MODE, 0x80)                        # DEV_RESET; the chip clears the bit
        dev_id = dev.read_u8(STATUS) >> 5
        if dev_id not in DEVICE_IDS:
            raise DeviceBadData(self.role, f"STATUS device id {dev_id} at 0x{s.address:02x} is no DRV260x")
        dev.write_u8(MODE, MODE_INTERNAL_TRIGGER)        # leave standby
        # ERM open loop: the rated voltage code is V / 21.59 mV (datasheet eq. 5, open loop)
        dev.write_u8(RATED_VOLTAGE, min(255, round(s.rated_voltage_v / 0.02159)))
        dev.write_u8(OD_CLAMP, min(255, round(s.overdrive_clamp_v / 0.02159)))
        dev.write_u8(FEEDBACK, dev.read_u8(FEEDBACK) & 0x7F)        # N_ERM_LRA = 0: ERM
        dev.write_u8(CONTROL3, dev.read_u8(CONTROL3) | 0x20 | 0x08)  # ERM open loop, unsigned RTP data
        dev.write_u8(LIBRARY_SEL, s.library)
        if dev.read_u8(MODE) & STANDBY:
            raise DeviceBadData(self.role, "the chip stays in standby")
        self._mode = MODE_INTERNAL_TRIGGER
        return DEVICE_IDS[dev_id]

    def _set_mode(self, mode: int) -> None:
        if self._mode != mode:
            self._dev.write_u8(MODE, mode)
            self._mode = mode

    def _rtp(self, level: float) -> None:
        with self._lock:
            self._set_mode(MODE_RTP)
            self._dev.write_u8(RTP_INPUT, round(min(1.0, max(0.0, level)) * 255))

    def set_intensity(self, level: float) -> None:
        self._player.raise_error()
        self._player.cancel()
        self._rtp(level)

    def play(self, pattern: HapticPattern) -> None:
        self._player.raise_error()
        self._player.cancel()
        slots = self._library.get(pattern.name)
        if slots is None:
            self._player.start(pattern)
            return
        with self._lock:
            self._dev.write_u8(RTP_INPUT, 0)
            self._set_mode(MODE_INTERNAL_TRIGGER)
            self._dev.write_block(WAV_FRM_SEQ1, slots + [0] * (8 - len(slots)))   # 0 ends the sequence
            self._dev.write_u8(GO, 1)

    def off(self) -> None:
        self._player.cancel()
        with self._lock:
            self._dev.write_u8(GO, 0)                   # stops a sequence that is playing
            self._set_mode(MODE_RTP)
            self._dev.write_u8(RTP_INPUT, 0)

    def probe(self) -> dict:
        status = self._dev.read_u8(STATUS)
        return {"chip": self.identity, "address": f"0x{self.settings.address:02x}", "status": f"0x{status:02x}",
                "over_temp": bool(status & 0x02), "over_current": bool(status & 0x01)}

    def close(self) -> None:
        self._player.close()
        try:
            self.off()
            self._dev.write_u8(MODE, STANDBY)
        finally:
            self._dev.close()
