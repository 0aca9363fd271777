"""Speech out: espeak-ng synthesises to a WAV stream, aplay plays it on the board's ALSA device.

A worker thread owns the two subprocesses. say() never blocks the loop: it puts the message
in a one-slot mailbox (newest wins: a message waiting behind the current one is replaced,
never queued up), and a message of higher priority than the one playing cuts it off.
Exit codes of both programs are checked; a failure is kept and raised as a DeviceError
from the next call, so the supervisor hears of it. Voice, rate and volume come from the
board file and can be changed while running (set_volume etc.); a change applies from the
next message.
"""
from __future__ import annotations

import logging
import shutil
import subprocess
import threading
from dataclasses import dataclass

from hal.errors import DeviceDisconnected, DeviceError
from hal.interfaces import PRIORITY_INFO
from hal.schema import setting
from hal.settings import SpeechOutSettings

log = logging.getLogger("hal.linux.speech")

# espeak-ng's amplitude runs 0..200 (100 is its default); volume 1.0 is 200.
_MAX_AMPLITUDE = 200


@dataclass(frozen=True)
class EspeakSpeechOutSettings(SpeechOutSettings):
    device: str = setting("default", doc="ALSA playback device for aplay -D (e.g. plughw:1,0)")
    espeak: str = setting("espeak-ng", doc="the espeak-ng program")
    aplay: str = setting("aplay", doc="the aplay program")
    pitch: int = setting(50, ge=0, le=99, doc="espeak-ng pitch")
    timeout_s: float = setting(30.0, gt=0, doc="longest a message may play before it is a fault")


class EspeakSpeechOut:
    role = "speech_out"

    def __init__(self, settings: EspeakSpeechOutSettings, ctx=None):
        self.settings = settings
        for prog in (settings.espeak, settings.aplay):
            if shutil.which(prog) is None:
                raise DeviceDisconnected(self.role, f"{prog} not found (apt-get install espeak-ng alsa-utils)")
        self.voice = settings.voice
        self.rate_wpm = settings.rate_wpm
        self.volume = settings.volume
        self._cv = threading.Condition()
        self._pending: tuple[str, int] | None = None    # the one-slot mailbox
        self._playing: tuple[str, int] | None = None
        self._procs: list[subprocess.Popen] = []
        self._cut = False                               # the current message was cut on purpose
        self._error: DeviceError | None = None
        self._closed = False
        self.spoken: list[str] = []                     # last few texts played, for diagnostics
        self._thread = threading.Thread(target=self._run, name="speech-out", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------- the contract
    def say(self, text: str, priority: int = PRIORITY_INFO) -> None:
        self._raise_error()
        with self._cv:
            self._pending = (text, priority)
            if self._playing is not None and priority > self._playing[1]:
                self._kill_current()
            self._cv.notify()

    def is_speaking(self) -> bool:
        self._raise_error()
        with self._cv:
            return self._playing is not None or self._pending is not None

    def cancel(self) -> None:
        with self._cv:
            self._pending = None
            self._kill_current()

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._pending = None
            self._kill_current()
            self._cv.notify()
        self._thread.join(timeout=5)

    # ------------------------------------------------------------- runtime changes
    def set_volume(self, volume: float) -> float:
        self.volume = min(1.0, max(0.0, float(volume)))
        return self.volume

    def set_rate(self, rate_wpm: int) -> int:
        self.rate_wpm = int(min(450, max(80, rate_wpm)))
        return self.rate_wpm

    def set_voice(self, voice: str) -> None:
        self.voice = voice

    # ------------------------------------------------------------- the worker
    def _raise_error(self) -> None:
        if self._error is not None:
            err, self._error = self._error, None   # reported once; the next message may work
            raise err

    def _kill_current(self) -> None:
        # caller holds the lock
        if self._procs:
            self._cut = True
            for p in self._procs:
                if p.poll() is None:
                    p.kill()

    def command(self, text: str) -> tuple[list[str], list[str]]:
        s = self.settings
        amplitude = str(round(self.volume * _MAX_AMPLITUDE))
        espeak = [s.espeak, "-v", self.voice, "-s", str(self.rate_wpm), "-a", amplitude, "-p", str(s.pitch),
                  "--stdout", "--", text]
        aplay = [s.aplay, "-q", "-D", s.device, "-"]
        return espeak, aplay

    def _run(self) -> None:
        while True:
            with self._cv:
                while self._pending is None and not self._closed:
                    self._cv.wait()
                if self._closed:
                    return
                self._playing, self._pending = self._pending, None
                self._cut = False
                espeak_cmd, aplay_cmd = self.command(self._playing[0])
                try:
                    synth = subprocess.Popen(espeak_cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
                    play = subprocess.Popen(aplay_cmd, stdin=synth.stdout, stderr=subprocess.PIPE)
                    synth.stdout.close()   # aplay owns the read end now; espeak sees EPIPE if aplay dies
                    self._procs = [synth, play]
                except OSError as exc:
                    self._error = DeviceError(self.role, f"cannot start speech: {exc}")
                    self._playing = None
                    continue
            self._wait(synth, play)

    def _wait(self, synth: subprocess.Popen, play: subprocess.Popen) -> None:
        text = self._playing[0]
        try:
            play_err = play.communicate(timeout=self.settings.timeout_s)[1]
            synth_err = synth.communicate(timeout=5)[1]
        except subprocess.TimeoutExpired:
            for p in (synth, play):
                p.kill()
            play_err, synth_err = b"timeout", b""
            play.returncode = play.returncode if play.returncode is not None else -9
        with self._cv:
            self._procs = []
            self._playing = None
            if self._cut:
                return             # killed on purpose (cancel, or a more urgent message)
            if synth.returncode != 0 or play.returncode != 0:
                who = "espeak-ng" if synth.returncode != 0 else "aplay"
                msg = (synth_err if synth.returncode != 0 else play_err) or b""
                self._error = DeviceError(self.role, f"{who} exited with {synth.returncode if who == 'espeak-ng' else play.returncode}: "
                                          f"{msg.decode(errors='replace').strip()[:200]}")
                log.error("speech out: %s", self._error)
                return
            self.spoken = (self.spoken + [text])[-20:]


def parse_wav_stream(data: bytes, role: str = "speech_out") -> tuple[int, "np.ndarray"]:
    """(rate_hz, int16 samples) of espeak-ng's --stdout WAV. It writes a streaming header
    (sizes 0x7fffffff), so the chunks are walked by hand and the data runs to the end."""
    import numpy as np
    if data[:4] != b"RIFF" or data[8:12] != b"WAVE":
        raise DeviceError(role, "espeak-ng did not write a WAV stream")
    pos, rate = 12, None
    while pos + 8 <= len(data):
        cid, size = data[pos:pos + 4], int.from_bytes(data[pos + 4:pos + 8], "little")
        if cid == b"fmt ":
            rate = int.from_bytes(data[pos + 12:pos + 16], "little")
        if cid == b"data":
            body = data[pos + 8:]
            return rate or 22050, np.frombuffer(body[: len(body) // 2 * 2], "<i2")
        pos += 8 + size
    raise DeviceError(role, "no data chunk in espeak-ng's output")


def synthesise_16k(text: str, voice: str, rate_wpm: int, pitch: int = 50, espeak: str = "espeak-ng",
                   timeout_s: float = 30.0, role: str = "speech_out") -> "np.ndarray":
    """text spoken by espeak-ng -> int16 mono at 16 kHz (the recogniser's rate): for the
    simulator's user and for test sets. DeviceError when espeak-ng is missing or fails."""
    from hal.linux.speech.recognizer import resample_to_16k
    if shutil.which(espeak) is None:
        raise DeviceDisconnected(role, f"{espeak} not found (apt-get install espeak-ng)")
    try:
        proc = subprocess.run([espeak, "-v", voice, "-s", str(rate_wpm), "-p", str(pitch), "--stdout", "--", text],
                              capture_output=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        raise DeviceError(role, f"espeak-ng took over {timeout_s:g} s for {text!r}") from None
    if proc.returncode != 0:
        raise DeviceError(role, f"espeak-ng exited with {proc.returncode}: "
                          f"{proc.stderr.decode(errors='replace').strip()[:200]}")
    rate, pcm = parse_wav_stream(proc.stdout, role)
    return resample_to_16k(pcm, rate)
