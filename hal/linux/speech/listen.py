"""Speech in: ALSA capture at 16 kHz mono -> pocketsphinx endpointer -> grammar decoder.

Capture is `arecord` in a subprocess (alsa-utils, already on any board that plays sound with
aplay): no Python audio binding to build, and a dead microphone shows as an exit code and
a message on stderr rather than a hang. A worker thread reads raw frames from its pipe,
feeds the endpointer (recognizer.StreamSegmenter, which widens each segment by a pre- and
post-roll), decodes each finished segment and puts the Utterance in a bounded
deque (the oldest is dropped when the loop does not poll). poll() only drains that deque.

Utterance.t_ns is the end of speech on the HAL clock: the clock when the frame was read,
minus the audio that was read after the endpointer's speech end.

The grammar comes from the application (set_phrases): hal knows nothing of commands.
Until it is set, audio is read and dropped.
"""
from __future__ import annotations

import collections
import logging
import shutil
import subprocess
import threading
from dataclasses import dataclass

from hal.errors import DeviceDisconnected, DeviceError
from hal.interfaces import Utterance
from hal.linux.speech.recognizer import SAMPLE_RATE_HZ, Recognizer, RecognizerTuning, StreamSegmenter
from hal.schema import setting
from hal.settings import SpeechInSettings

log = logging.getLogger("hal.linux.speech")

QUEUE_LEN = 8


@dataclass(frozen=True)
class PocketsphinxSpeechInSettings(SpeechInSettings):
    device: str = setting("default", doc="ALSA capture device for arecord -D (e.g. plughw:1,0)")
    arecord: str = setting("arecord", doc="the arecord program")
    vad_mode: int = setting(RecognizerTuning.vad_mode, ge=0, le=3, doc="endpointer aggressiveness")
    max_utterance_s: float = setting(RecognizerTuning.max_utterance_s, gt=0.5, le=30)

    def __post_init__(self):
        if self.sample_rate_hz != SAMPLE_RATE_HZ:
            raise ValueError(f"sample_rate_hz: the en-us model needs {SAMPLE_RATE_HZ} Hz, got {self.sample_rate_hz}")

    def tuning(self) -> RecognizerTuning:
        return RecognizerTuning(vad_mode=self.vad_mode,
                                max_utterance_s=self.max_utterance_s)


def arecord_command(s: PocketsphinxSpeechInSettings) -> list[str]:
    return [s.arecord, "-q", "-D", s.device, "-f", "S16_LE", "-r", str(SAMPLE_RATE_HZ), "-c", "1", "-t", "raw"]


class PocketsphinxSpeechIn:
    role = "speech_in"

    def __init__(self, settings: PocketsphinxSpeechInSettings, ctx, source=None, phrases=None):
        """source: a file-like object of raw 16 kHz int16 audio in place of arecord (tests,
        replays). Without it arecord is started on settings.device. phrases: the grammar now
        (else the application sets it with set_phrases)."""
        self.settings = settings
        self.clock = ctx.clock
        self._recognizer: Recognizer | None = None
        self._rec_lock = threading.Lock()
        self._queue: collections.deque[Utterance] = collections.deque(maxlen=QUEUE_LEN)
        self._lock = threading.Lock()
        self._seq = 0
        self._error: DeviceError | None = None
        self._closed = False
        self._proc = None
        if phrases is not None:
            self.set_phrases(phrases)
        if source is None:
            if shutil.which(settings.arecord) is None:
                raise DeviceDisconnected(self.role, f"{settings.arecord} not found (apt-get install alsa-utils)")
            self._proc = subprocess.Popen(arecord_command(settings), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
            source = self._proc.stdout
        self._source = source
        self._thread = threading.Thread(target=self._run, name="speech-in", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------- the contract
    def set_phrases(self, phrases) -> None:
        """The command phrases to recognise (whole phrases only); replaces any earlier set."""
        with self._rec_lock:
            if self._recognizer is None:
                self._recognizer = Recognizer(phrases, self.settings.tuning())
            else:
                self._recognizer.set_phrases(phrases)

    def poll(self) -> list[Utterance]:
        with self._lock:
            if self._error is not None:
                raise self._error
            out = list(self._queue)
            self._queue.clear()
        return out

    def close(self) -> None:
        self._closed = True
        if self._proc is not None and self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(timeout=2)
            except subprocess.TimeoutExpired:
                self._proc.kill()
        self._thread.join(timeout=5)

    # ------------------------------------------------------------- the worker
    def _run(self) -> None:
        try:
            self._capture()
        except Exception as exc:   # the worker must report, never die silently
            with self._lock:
                self._error = exc if isinstance(exc, DeviceError) else DeviceError(self.role, f"recogniser failed: {exc}")
            log.error("speech in: %s", self._error)

    def _capture(self) -> None:
        seg = StreamSegmenter(self.settings.tuning())
        step = seg.frame_bytes
        while not self._closed:
            frame = self._source.read(step)
            now_ns = self.clock.now_ns()
            if not frame or len(frame) < step:
                if self._closed:
                    return
                if self._proc is not None:
                    rc = self._proc.wait(timeout=2)
                    err = self._proc.stderr.read().decode(errors="replace").strip()
                    raise DeviceDisconnected(self.role, f"arecord exited with {rc}: {err[:200]}")
                for _, end_s, pcm in seg.flush():    # a source file ended
                    self._decode(pcm, end_s, seg.read_s, now_ns)
                return
            for _, end_s, pcm in seg.feed(frame):
                self._decode(pcm, end_s, seg.read_s, now_ns)

    def _decode(self, pcm: bytes, end_s: float, read_s: float, now_ns: int) -> None:
        with self._rec_lock:
            rec = self._recognizer
            if rec is None:
                log.warning("speech in: speech heard before the application set the grammar; dropped")
                return
            text, conf = rec.decode_segment(pcm)
        t_ns = now_ns - int(max(0.0, read_s - end_s) * 1e9)
        with self._lock:
            self._seq += 1
            self._queue.append(Utterance(t_ns, self._seq, text, conf))
        log.debug("heard %r (%.2f)", text, conf)
