"""Speech in: ALSA capture at 16 kHz mono -> pocketsphinx endpointer -> grammar decoder in a
child process.

Capture is `arecord` in a subprocess (alsa-utils, already on any board that plays sound with
aplay): no Python audio binding to build, and a dead microphone shows as an exit code and
a message on stderr rather than a hang. The capture thread reads raw frames from its pipe and
feeds the endpointer (recognizer.StreamSegmenter, which widens each segment by a pre- and
post-roll); it never waits for a decode, so the pipe never overflows. Each finished segment
goes into a bounded queue; the decode thread hands it to the recogniser's child process
(decoder_proc.DecoderProcess) and puts the Utterance in a bounded deque (the oldest is
dropped when the loop does not poll). poll() only drains that deque.

Why a child process: pocketsphinx holds the GIL while it decodes; decoded in this process it
stalled the robot's loop to about a quarter of its rate for ~0.2 s per utterance (README.md
here). While the decode thread waits on the child's pipe it holds no GIL.

A dead or hung child (no answer within hang_timeout_s + the segment's length) is killed and
reported: poll() raises the DeviceError until a new child runs (the supervisor stops the
robot and latches the fault: the user could not have said "stop"). The decode thread restarts
it with a doubling backoff (RESTART_BACKOFF_S); segments that ended before the new child was
ready are dropped (a "go" said to a dead recogniser must not act seconds later).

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
from hal.backoff import Backoff
from hal.linux.speech.decoder_proc import HANG_TIMEOUT_S, START_TIMEOUT_S, DecoderProcess
from hal.linux.speech.recognizer import SAMPLE_RATE_HZ, RecognizerTuning, StreamSegmenter
from hal.schema import setting
from hal.settings import SpeechInSettings

log = logging.getLogger("hal.linux.speech")

QUEUE_LEN = 8
RESTART_BACKOFF_S = (0.5, 8.0)     # first and longest wait before starting a new child
HEALTH_CHECK_S = 0.5               # an idle child is checked this often (a death is seen at once)
BACKOFF_RESET_S = 30.0             # a child that lives this long resets the backoff


@dataclass(frozen=True)
class PocketsphinxSpeechInSettings(SpeechInSettings):
    device: str = setting("default", doc="ALSA capture device for arecord -D (e.g. plughw:1,0)")
    arecord: str = setting("arecord", doc="the arecord program")
    vad_mode: int = setting(RecognizerTuning.vad_mode, ge=0, le=3, doc="endpointer aggressiveness")
    max_utterance_s: float = setting(RecognizerTuning.max_utterance_s, gt=0.5, le=30)
    hang_timeout_s: float = setting(HANG_TIMEOUT_S, gt=0.5, le=120,
                                    doc="a decode longer than this plus the segment's length is a hung recogniser")
    start_timeout_s: float = setting(START_TIMEOUT_S, gt=1, le=600, doc="the recogniser process's start-up limit")
    speaker_transform: str = setting("", doc="the user's enrolment transform (python -m hal.linux.speech.adapt); "
                                             "empty: the speaker-independent model")

    def __post_init__(self):
        if self.sample_rate_hz != SAMPLE_RATE_HZ:
            raise ValueError(f"sample_rate_hz: the en-us model needs {SAMPLE_RATE_HZ} Hz, got {self.sample_rate_hz}")
        if self.speaker_transform:
            # checked here, at board load, so a bad file stops start-up with its reason
            # instead of a recogniser process that keeps failing to start
            from hal.linux.speech.adapt import check_transform
            check_transform(self.speaker_transform)

    def tuning(self) -> RecognizerTuning:
        return RecognizerTuning(vad_mode=self.vad_mode,
                                max_utterance_s=self.max_utterance_s,
                                mllr_path=self.speaker_transform)


def arecord_command(s: PocketsphinxSpeechInSettings) -> list[str]:
    return [s.arecord, "-q", "-D", s.device, "-f", "S16_LE", "-r", str(SAMPLE_RATE_HZ), "-c", "1", "-t", "raw"]


@dataclass(frozen=True)
class _Pending:
    pcm: bytes
    t_ns: int          # end of speech on the HAL clock


class PocketsphinxSpeechIn:
    role = "speech_in"

    def __init__(self, settings: PocketsphinxSpeechInSettings, ctx, source=None, phrases=None,
                 decoder: DecoderProcess | None = None):
        """source: a file-like object of raw 16 kHz int16 audio in place of arecord (tests,
        replays). Without it arecord is started on settings.device. phrases: the grammar now
        (else the application sets it with set_phrases). decoder: the recogniser process
        (tests); by default one with the settings' tuning and timeouts."""
        self.settings = settings
        self.clock = ctx.clock
        self.decoder = decoder or DecoderProcess(settings.tuning(), self.role, settings.start_timeout_s,
                                                 settings.hang_timeout_s)
        self._queue: collections.deque[Utterance] = collections.deque(maxlen=QUEUE_LEN)
        self._segments: collections.deque[_Pending] = collections.deque(maxlen=QUEUE_LEN)
        self._lock = threading.Lock()
        self._wake = threading.Condition(self._lock)
        self._seq = 0
        self._busy = False                           # the decode thread holds a segment
        self._error: DeviceError | None = None       # the capture's: permanent
        self._decoder_error: DeviceError | None = None   # the recogniser's: until a restart
        self._closed = False
        self._proc = None
        if phrases is not None:
            self.set_phrases(phrases)
        if source is None:
            if shutil.which(settings.arecord) is None:
                self.decoder.close()
                raise DeviceDisconnected(self.role, f"{settings.arecord} not found (apt-get install alsa-utils)")
            self._proc = subprocess.Popen(arecord_command(settings), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
            source = self._proc.stdout
        self._source = source
        self._decoding = threading.Thread(target=self._decode_run, name="speech-decode", daemon=True)
        self._decoding.start()
        self._thread = threading.Thread(target=self._run, name="speech-in", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------- the contract
    def set_phrases(self, phrases) -> None:
        """The command phrases to recognise (whole phrases only); replaces any earlier set.
        A word missing from the dictionary raises ValueError. A recogniser process that
        cannot start is not raised here: poll() reports it while it is being restarted."""
        try:
            self.decoder.set_phrases(phrases)
        except DeviceError as exc:
            self._decoder_failed(exc)

    def poll(self) -> list[Utterance]:
        with self._lock:
            err = self._error or self._decoder_error
            if err is not None:
                raise err
            out = list(self._queue)
            self._queue.clear()
        return out

    def close(self) -> None:
        with self._lock:
            self._closed = True
            self._wake.notify_all()
        if self._proc is not None and self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(timeout=2)
            except subprocess.TimeoutExpired:
                self._proc.kill()
        self._thread.join(timeout=5)
        self._decoding.join(timeout=5)
        self.decoder.close()

    # ------------------------------------------------------------- capture
    def _run(self) -> None:
        try:
            self._capture()
        except Exception as exc:   # the worker must report, never die silently
            with self._lock:
                self._error = exc if isinstance(exc, DeviceError) else DeviceError(self.role, f"capture failed: {exc}")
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
                    self._enqueue(pcm, end_s, seg.read_s, now_ns)
                with self._lock:                     # this thread ends when all of it is decoded
                    self._wake.wait_for(lambda: self._closed or self._decoder_error is not None
                                        or (not self._segments and not self._busy))
                return
            for _, end_s, pcm in seg.feed(frame):
                self._enqueue(pcm, end_s, seg.read_s, now_ns)

    def _enqueue(self, pcm: bytes, end_s: float, read_s: float, now_ns: int) -> None:
        t_ns = now_ns - int(max(0.0, read_s - end_s) * 1e9)
        with self._lock:
            if len(self._segments) == self._segments.maxlen:
                log.warning("speech in: the recogniser is behind; dropped the oldest segment")
            self._segments.append(_Pending(pcm, t_ns))
            self._wake.notify_all()

    # ------------------------------------------------------------- decoding (its own thread)
    def _decode_run(self) -> None:
        backoff = Backoff(*RESTART_BACKOFF_S)
        healthy_since_ns: int | None = None
        while True:
            with self._lock:
                if self._busy:                 # the previous segment is done (or dropped)
                    self._busy = False
                    self._wake.notify_all()
                if not self._segments and not self._closed:
                    self._wake.wait(HEALTH_CHECK_S)
                if self._closed:
                    return
                item = self._segments.popleft() if self._segments else None
                self._busy = item is not None
                failed = self._decoder_error is not None
            if self.decoder.phrases is None:
                if item is not None:
                    log.warning("speech in: speech heard before the application set the grammar; dropped")
                continue
            if failed or not self.decoder.alive():
                if not failed:
                    self._decoder_failed(DeviceError(self.role, "the recogniser process exited"))
                self._restart(backoff)
                healthy_since_ns = self.clock.now_ns()
                continue          # segments that waited for the restart are stale (see the docstring)
            if healthy_since_ns is not None and self.clock.now_ns() - healthy_since_ns > BACKOFF_RESET_S * 1e9:
                backoff.reset()
                healthy_since_ns = None
            if item is None:
                continue
            try:
                res = self.decoder.decode(item.pcm)
            except DeviceError as exc:
                self._decoder_failed(exc)
                continue
            with self._lock:
                self._seq += 1
                self._queue.append(Utterance(item.t_ns, self._seq, res.text, res.confidence))
            log.debug("heard %r (%.2f, %.0f ms CPU)", res.text, res.confidence, res.cpu_s * 1e3)

    def _decoder_failed(self, exc: DeviceError) -> None:
        with self._lock:
            if self._closed:
                return
            self._decoder_error = exc
            self._wake.notify_all()
        log.error("speech in: %s", exc)

    def _restart(self, backoff: Backoff) -> None:
        """Start new children until one runs (or close), waiting backoff delays between."""
        while True:
            delay_s = backoff.failed()
            with self._lock:
                if self._closed or self._wake.wait_for(lambda: self._closed, delay_s):
                    return
            try:
                self.decoder.restart()
            except (DeviceError, ValueError) as exc:
                log.error("speech in: recogniser restart failed: %s", exc)
                continue
            with self._lock:
                self._decoder_error = None
                stale = len(self._segments)
                self._segments.clear()
            log.warning("speech in: recogniser process %s running again%s", self.decoder.pid,
                        f"; dropped {stale} segment(s) heard while it was down" if stale else "")
            return
