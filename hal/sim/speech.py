"""The simulated user's voice: SpeechIn for the sim board.

With `recognise = true` (boards/sim.toml), each scripted phrase is spoken by espeak-ng (the
user's voice, rate and pitch from the settings; cached on disk per text and voice), placed in
a continuous 16 kHz microphone stream at the time the script says the user starts speaking,
over pink background noise at the set level, and run through the Linux backend's own
endpointer (hal/linux/speech/recognizer.py: StreamSegmenter) in a worker thread and its
recogniser child process (hal/linux/speech/decoder_proc.py: DecoderProcess), as the robot's
microphone worker does. A child that dies or hangs is reported by poll() as a DeviceError
until it has been restarted (with the robot backend's backoff, in wall time; with the
virtual clock, once a poll has raised the error, sim time stands still while the first
restart runs); what was said meanwhile is dropped, as on the robot. (The `asr-crash` fault
is injected at poll and does not kill the child.)

Time. The stream's sample 0 is the world's t0. An Utterance's t_ns is the endpointer's end of
speech, as on the robot. It is delivered at the sim time the real worker would have it: the
segment is complete when the endpointer decides (stream time), its decode starts then (or
when the decode before it ends: one worker) and takes the decode's CPU time in the child
times `decode_cpu_scale`, so a slow recogniser shows as latency. With the virtual clock the
sim waits for the worker at every clock advance (never inside the robot's tick), so a
result's sim time does not depend on how fast this machine ran the sim. CPU time varies by
a few ms from run to run, so the tick that hears a phrase can differ by one between runs.
With --realtime the worker runs alongside the loop, as on the robot, and a result is never
earlier than the wall clock at which it was ready.

The user repeats a phrase (slower, as people do) when the robot's speech contains
`repeat_cue` within REPEAT_WINDOW_S of the phrase's end, at most `repeats` times.

With `recognise = false` the phrases arrive as text after `latency_ms` (the world's model of
the phrase's end: 0.3 s + 0.35 s per word), for tests about something else and machines
without espeak-ng or pocketsphinx.
"""
from __future__ import annotations

import collections
import hashlib
import logging
import os
import subprocess
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hal.errors import ConfigError, DeviceDisconnected, DeviceError
from hal.interfaces import Utterance
from hal.linux.speech.listen import QUEUE_LEN
from hal.schema import setting
from hal.settings import SpeechInSettings
from hal.sim.devices import _stream, _world, raise_bus_fault

log = logging.getLogger("hal.sim.speech")

SAMPLE_RATE_HZ = 16000
CACHE_VERSION = 1              # bump when the synthesis or its post-processing changes
NOISE_LOOP_S = 8.0             # the background noise is a seamless loop this long
REPEAT_RATE_FACTOR = 0.85      # asked to repeat, people speak more slowly
REPEAT_WINDOW_S = 6.0          # a request to repeat refers to a phrase that ended this recently
ACTIVE_FRACTION = 0.02         # of the peak: samples above it are speech (level, start, end)
SETTLE_WAIT_S = 0.05           # the sim re-checks the worker at least this often


@dataclass(frozen=True)
class SimSpeechInSettings(SpeechInSettings):
    recognise: bool = setting(True, doc="phrases go through espeak-ng audio and the real recogniser; "
                                        "false: as text after latency_ms")
    latency_ms: float = setting(250.0, ge=0, le=5000, doc="text path: end of the utterance to the recognised text")
    voice: str = setting("en-us", doc="espeak-ng voice of the simulated user")
    rate_wpm: int = setting(160, ge=80, le=450, doc="the user's speaking rate")
    pitch: int = setting(50, ge=0, le=99, doc="espeak-ng pitch of the user's voice")
    speech_level_dbfs: float = setting(-26.0, ge=-60, le=-3, doc="RMS of the user's voice at the microphone")
    noise_level_dbfs: float = setting(-50.0, ge=-120, le=-3, doc="RMS of the background (pink) noise")
    decode_cpu_scale: float = setting(1.0, gt=0, le=100, doc="sim seconds per CPU second of decoding "
                                                             "(1: this machine; more for a slower board)")
    repeats: int = setting(2, ge=0, le=5, doc="times the user says a phrase again when asked")
    repeat_cue: str = setting("say that again", doc="words of the robot that make the user repeat")
    repeat_delay_s: float = setting(2.0, ge=0, le=10, doc="start of the robot's request to the user's repeat")
    cache_dir: str = setting("", doc="synthesised phrases; default ~/.cache/robotapp/sim-speech-v1")
    espeak: str = setting("espeak-ng", doc="the espeak-ng program")

    def __post_init__(self):
        if self.recognise and self.sample_rate_hz != SAMPLE_RATE_HZ:
            raise ValueError(f"sample_rate_hz: the recogniser's model needs {SAMPLE_RATE_HZ} Hz, "
                             f"got {self.sample_rate_hz}")


# ---------------------------------------------------------------- the user's voice

def _cache_dir(setting_dir: str) -> Path | None:
    if os.environ.get("ROBOTAPP_SIM_SPEECH_CACHE", "1") == "0":
        return None
    if setting_dir:
        return Path(setting_dir).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "robotapp" / f"sim-speech-v{CACHE_VERSION}"


_espeak_versions: dict[str, str] = {}


def _espeak_version(espeak: str) -> str:
    # part of the cache key: another espeak-ng release speaks differently
    if espeak not in _espeak_versions:
        try:
            out = subprocess.run([espeak, "--version"], capture_output=True, timeout=10)
        except (OSError, subprocess.TimeoutExpired) as exc:
            raise DeviceDisconnected("speech_in", f"cannot run {espeak} ({exc}); install espeak-ng "
                                                  "or set [speech_in] recognise = false") from None
        _espeak_versions[espeak] = out.stdout.decode(errors="replace").strip()
    return _espeak_versions[espeak]


_voice_memo: dict[tuple, np.ndarray] = {}


def user_voice(text: str, voice: str, rate_wpm: int, pitch: int, espeak: str = "espeak-ng",
               cache_dir: str = "") -> np.ndarray:
    """The phrase as espeak-ng says it: int16 at 16 kHz, silence before and after trimmed.
    Cached in memory and on disk (keyed by espeak-ng's version, voice, rate, pitch, text)."""
    from hal.linux.speech.say import synthesise_16k
    key = (_espeak_version(espeak), voice, int(rate_wpm), int(pitch), text)
    if key in _voice_memo:
        return _voice_memo[key]
    cache = _cache_dir(cache_dir)
    name = hashlib.sha1(repr(key).encode()).hexdigest()[:20] + ".npy"
    path = cache / name if cache else None
    pcm = None
    if path is not None and path.exists():
        try:
            pcm = np.load(path)
        except (OSError, ValueError):
            pcm = None           # a damaged file is made again
    if pcm is None:
        pcm = _trim(synthesise_16k(text, voice, rate_wpm, pitch, espeak=espeak, role="speech_in"))
        if path is not None:
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                tmp = path.parent / f".{name}.{os.getpid()}.tmp.npy"
                np.save(tmp, pcm)
                tmp.replace(path)    # atomic: a concurrent run never reads half a file
            except OSError:
                pass                 # a read-only home only costs the synthesis
    _voice_memo[key] = pcm
    return pcm


def _active(x: np.ndarray) -> np.ndarray:
    a = np.abs(x.astype(np.float64))
    return a > ACTIVE_FRACTION * (a.max() if len(a) else 0.0)


def _trim(pcm: np.ndarray) -> np.ndarray:
    idx = np.flatnonzero(_active(pcm))
    if not len(idx):
        raise DeviceError("speech_in", "espeak-ng produced silence")
    return np.ascontiguousarray(pcm[idx[0]: idx[-1] + 1])


def at_level(pcm: np.ndarray, level_dbfs: float) -> np.ndarray:
    """float samples (int16 scale) with the RMS of the active speech at level_dbfs."""
    x = pcm.astype(np.float64)
    act = x[_active(pcm)]
    rms = float(np.sqrt(np.mean(act ** 2))) if len(act) else 1.0
    return (x * (32768.0 * 10 ** (level_dbfs / 20) / max(rms, 1e-9))).astype(np.float32)


def pink_noise(n: int, level_dbfs: float, rng: np.random.Generator) -> np.ndarray:
    """A seamless loop of n samples of 1/f noise (the spectrum of most indoor background)
    with RMS level_dbfs, int16 scale."""
    spec = np.fft.rfft(rng.standard_normal(n))
    f = np.arange(len(spec), dtype=np.float64)
    f[0] = np.inf            # no DC
    f[1:] = np.sqrt(f[1:])
    x = np.fft.irfft(spec / f, n)
    return (x * (32768.0 * 10 ** (level_dbfs / 20) / (np.std(x) + 1e-12))).astype(np.float32)


class MicStream:
    """The microphone: background noise everywhere, the user's phrases where they are said."""

    def __init__(self, noise: np.ndarray):
        self.noise = noise
        self._phrases: list[tuple[int, np.ndarray]] = []     # (first sample, float samples)

    def add(self, start_sample: int, samples: np.ndarray) -> None:
        self._phrases.append((int(start_sample), samples))

    def render(self, a: int, b: int) -> bytes:
        """Samples [a, b) of the stream, int16 little-endian."""
        n = len(self.noise)
        out = self.noise[np.arange(a, b) % n].astype(np.float64)
        for start, x in self._phrases:
            lo, hi = max(a, start), min(b, start + len(x))
            if lo < hi:
                out[lo - a: hi - a] += x[lo - start: hi - start]
        self._phrases = [(s, x) for s, x in self._phrases if s + len(x) > b]     # bounded
        return np.clip(np.round(out), -32768, 32767).astype("<i2").tobytes()


# ---------------------------------------------------------------- the recogniser worker

@dataclass
class Decoded:
    deliver_ns: int          # sim time the result is there (decode end)
    decided_ns: int          # sim time the endpointer closed the segment
    utterance: Utterance
    start_ns: int            # the endpointer's speech start and end
    end_ns: int
    cpu_ns: int              # decode CPU time


class RecogniserWorker:
    """The Linux backend's endpointer + recogniser over the sim microphone, in a thread, with
    each result stamped with the sim time it would be ready (see the module docstring)."""

    def __init__(self, t0_ns: int, cpu_scale: float, wall_clock=None):
        from hal.linux.speech.decoder_proc import DecoderProcess
        from hal.linux.speech.recognizer import RecognizerTuning, StreamSegmenter
        self.t0_ns = t0_ns
        self.cpu_scale = cpu_scale
        self.wall_clock = wall_clock            # realtime: results never before the decode ends
        self.tuning = RecognizerTuning()
        self._segmenter = StreamSegmenter(self.tuning)
        self.frame_bytes = self._segmenter.frame_bytes
        self._decoder = DecoderProcess(self.tuning, "speech_in")
        self._cv = threading.Condition()
        self._inbox: collections.deque[bytes] = collections.deque()
        self._up_from_s = 0.0                   # stream time the (re)started child was ready
        self._pushed = 0                        # bytes handed over / consumed by the worker
        self._consumed = 0
        self._busy_until_ns = 0
        self._results: list[Decoded] = []
        self._seq = 0
        self.error: DeviceError | None = None
        self.error_reported = False             # a poll has raised self.error
        self._restarting = False                # the first restart after a failure is running
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="sim-speech-in", daemon=True)
        self._thread.start()

    def set_phrases(self, phrases) -> None:
        """ValueError for a word the dictionary lacks; a child that cannot start is reported
        by poll() (self.error) and restarted by the worker at its next segment."""
        try:
            self._decoder.set_phrases(phrases)
        except DeviceError as exc:
            self._failed(exc)

    def push(self, pcm: bytes) -> None:
        with self._cv:
            self._inbox.append(pcm)
            self._pushed += len(pcm)
            self._cv.notify_all()

    def settle(self) -> None:
        """Return once the worker has consumed all audio handed over and decoded what it
        found (the virtual clock: the sim waits, so decoding never overlaps a robot tick)."""
        with self._cv:
            while not self._closed:
                if self.error is not None:
                    # a dead child: a poll must see the error first; then sim time stands still
                    # while the first restart runs (a failed one lets the sim go on, poll raising)
                    if not self.error_reported or not self._restarting:
                        return
                elif self._consumed == self._pushed:
                    return
                self._cv.wait(SETTLE_WAIT_S)

    def take_due(self, now_ns: int) -> list[Decoded]:
        with self._cv:
            due = [r for r in self._results if r.deliver_ns <= now_ns]
            self._results = [r for r in self._results if r.deliver_ns > now_ns]
        return due

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify_all()
        self._thread.join(timeout=10)
        self._decoder.close()

    def _run(self) -> None:
        try:
            self._loop()
        except Exception as exc:     # the worker reports, never dies silently
            self._failed(exc if isinstance(exc, DeviceError) else DeviceError("speech_in", f"recogniser failed: {exc}"))

    def _failed(self, err: DeviceError) -> None:
        log.error("sim speech in: %s", err)
        with self._cv:
            self.error = err
            self.error_reported = False
            self._cv.notify_all()

    def _restart(self) -> bool:
        """New children (backoff between, wall time) until one runs; False when closed."""
        from hal.backoff import Backoff
        from hal.linux.speech.listen import RESTART_BACKOFF_S
        backoff = Backoff(*RESTART_BACKOFF_S)
        with self._cv:
            self._restarting = True
        while True:
            with self._cv:
                if self._cv.wait_for(lambda: self._closed, backoff.failed()):
                    return False
            try:
                self._decoder.restart()
            except (DeviceError, ValueError) as exc:
                log.error("sim speech in: recogniser restart failed: %s", exc)
                with self._cv:
                    self._restarting = False
                    self._cv.notify_all()
                continue
            log.warning("sim speech in: recogniser process %s running again", self._decoder.pid)
            with self._cv:
                self.error = None
                self._restarting = False
                # as on the robot: what was said while it was down is dropped, not decoded late
                self._up_from_s = self._pushed / 2 / SAMPLE_RATE_HZ
                self._cv.notify_all()
            return True

    def _loop(self) -> None:
        pending = b""
        seg = self._segmenter
        while True:
            with self._cv:
                while not self._inbox and not self._closed:
                    self._cv.wait()
                if self._closed:
                    return
                chunk = self._inbox.popleft()
                failed = self.error is not None
            if failed and not self._restart():      # set_phrases could not start one: try again
                return
            pending += chunk
            whole = len(pending) // self.frame_bytes * self.frame_bytes
            for off in range(0, whole, self.frame_bytes):
                for start_s, end_s, pcm in seg.feed(pending[off: off + self.frame_bytes]):
                    self._decode(start_s, end_s, pcm, seg.read_s)
            pending = pending[whole:]
            with self._cv:
                self._consumed += len(chunk)
                self._cv.notify_all()

    def _decode(self, start_s: float, end_s: float, pcm: bytes, read_s: float) -> None:
        if end_s < self._up_from_s:
            log.warning("sim speech in: dropped a segment heard while the recogniser was down")
            return
        ready_ns = self.t0_ns + int(round(read_s * 1e9))          # the endpointer's decision
        start_ns = max(ready_ns, self._busy_until_ns)
        if self._decoder.phrases is None:
            log.warning("sim speech in: speech heard before the application set the grammar; dropped")
            return
        try:
            res = self._decoder.decode(pcm)
        except DeviceError as exc:
            self._failed(exc)
            self._restart()
            return
        text, conf = res.text, res.confidence
        cpu = int(res.cpu_s * 1e9)
        deliver = start_ns + int(cpu * self.cpu_scale)
        if self.wall_clock is not None:
            deliver = max(deliver, self.wall_clock())
        self._busy_until_ns = deliver
        self._seq += 1
        utt = Utterance(self.t0_ns + int(round(end_s * 1e9)), self._seq, text, conf)
        with self._cv:
            self._results.append(Decoded(deliver, ready_ns, utt, self.t0_ns + int(round(start_s * 1e9)), utt.t_ns, cpu))
            if len(self._results) > QUEUE_LEN:       # bounded, as the robot's worker: oldest dropped
                log.warning("sim speech in: nobody polls; dropped %r", self._results.pop(0).utterance.text)


# ---------------------------------------------------------------- the device

@dataclass
class Phrase:
    """One thing the user said: its truth, and what the robot's SpeechIn made of it."""
    text: str
    start_ns: int
    end_ns: int                   # the true end of speech (text path: the world's model)
    repeat: int = 0               # 0 as scripted, n: the n-th time the user says it again
    repeated: bool = False        # the user has already said it again
    first_start_ns: int | None = None   # start of the scripted phrase this repeats (None: itself)
    heard: list = field(default_factory=list)    # dicts, see SimSpeechIn.phrase_log


class SimSpeechIn:
    """The scenario's spoken phrases through espeak-ng and the real recogniser, or as text
    (recognise = false). See the module docstring."""
    role = "speech_in"

    def __init__(self, settings: SimSpeechInSettings, ctx):
        self.world = _world(ctx)
        self.clock = ctx.clock
        self.settings = settings
        # a run may override the board (robotapp sim --speech text|recogniser)
        override = (ctx.options or {}).get("speech")
        self.recognise = settings.recognise if override is None else override == "recogniser"
        self.latency_ns = int(settings.latency_ms * 1e6)
        self.phrases: list[Phrase] = []
        self.unmatched: list[dict] = []           # results that overlap no phrase (noise)
        self._next = 0                            # text path: next entry of the world's script
        self._seq = 0
        self._spoken_seen = 0
        self._announced = 0                       # phrases whose end is in the world's events
        self.closed = False
        self._worker: RecogniserWorker | None = None
        if self.recognise:
            self._init_audio(ctx)

    # ------------------------------------------------------------- setup (audio)
    def _init_audio(self, ctx) -> None:
        s, w = self.settings, self.world
        try:
            import pocketsphinx  # noqa: F401  (the recogniser's model comes with it)
        except ImportError:
            raise DeviceDisconnected(self.role, "pocketsphinx is not installed (pip install pocketsphinx) "
                                                "or set [speech_in] recognise = false") from None
        self._voices: dict[tuple[str, int], np.ndarray] = {}
        for sp in w.sc.speech:          # synthesise everything now: nothing spawns espeak-ng mid-run
            for rate in (s.rate_wpm, self._repeat_rate()):
                self._voice(sp.text, rate)
        noise_n = int(NOISE_LOOP_S * SAMPLE_RATE_HZ)
        self.mic = MicStream(pink_noise(noise_n, s.noise_level_dbfs, _stream(w.seed, "speech-noise")))
        for sp in w.sc.speech:
            self._say(sp.text, w.t0_ns + int(round(sp.at_s * 1e9)), 0)
        self._rendered = 0               # samples handed to the worker
        realtime = bool(getattr(ctx.clock, "realtime", False))
        self._worker = RecogniserWorker(w.t0_ns, s.decode_cpu_scale, ctx.clock.now_ns if realtime else None)
        self._realtime = realtime
        ctx.clock.on_advance(self._advance)

    def _repeat_rate(self) -> int:
        return max(80, int(round(self.settings.rate_wpm * REPEAT_RATE_FACTOR)))

    def _voice(self, text: str, rate: int) -> np.ndarray:
        key = (text, rate)
        if key not in self._voices:
            s = self.settings
            try:
                pcm = user_voice(text, s.voice, rate, s.pitch, s.espeak, s.cache_dir)
            except DeviceError as exc:
                raise ConfigError(getattr(self.world.sc, "path", "") or "<scenario>", "speech",
                                  f"cannot synthesise {text!r} with voice {s.voice!r}: {exc}") from None
            self._voices[key] = at_level(pcm, s.speech_level_dbfs)
        return self._voices[key]

    def _say(self, text: str, start_ns: int, repeat: int, first_start_ns: int | None = None) -> None:
        x = self._voice(text, self.settings.rate_wpm if repeat == 0 else self._repeat_rate())
        start = int(round((start_ns - self.world.t0_ns) * SAMPLE_RATE_HZ / 1e9))
        self.mic.add(start, x)
        end_ns = self.world.t0_ns + int(round((start + len(x)) * 1e9 / SAMPLE_RATE_HZ))
        self.phrases.append(Phrase(text.lower(), start_ns, end_ns, repeat, first_start_ns=first_start_ns))

    # ------------------------------------------------------------- the contract
    def set_phrases(self, phrases) -> None:
        """The command phrases to recognise (the text path passes any text through)."""
        if self._worker is not None:
            self._worker.set_phrases(phrases)

    def poll(self) -> list[Utterance]:
        if self.closed:
            raise DeviceError(self.role, "read after close")
        now = self.clock.now_ns()
        self.world.sync(now)
        if self._worker is not None:
            self._advance(now)
        raise_bus_fault(self.world, self.role, now)
        return self._poll_audio(now) if self._worker is not None else self._poll_text(now)

    def close(self) -> None:
        self.closed = True
        if self._worker is not None:
            self._worker.close()

    # ------------------------------------------------------------- text path
    def _poll_text(self, now: int) -> list[Utterance]:
        script = self.world.speech_script
        out = []
        while self._next < len(script) and script[self._next][0] + self.latency_ns <= now:
            end_ns, text, conf = script[self._next]
            self._next += 1
            self._seq += 1
            utt = Utterance(end_ns, self._seq, text, conf)
            words = max(1, len(text.split()))        # the world's model of the phrase's length
            phrase = Phrase(text, end_ns - int((0.3 + 0.35 * words) * 1e9), end_ns)
            phrase.heard.append(self._heard_record(utt, now, end_ns + self.latency_ns))
            self.phrases.append(phrase)
            self._announce(phrase)
            out.append(utt)
        return out

    # ------------------------------------------------------------- audio path
    def _advance(self, now: int) -> None:
        """Hand the microphone's audio up to now to the worker, let the user react to what the
        robot said, and (virtual clock) wait for any result that could be due."""
        if self.closed:
            return
        w = self.world
        self._react(now)
        upto = (now - w.t0_ns) * SAMPLE_RATE_HZ // 1_000_000_000
        if upto > self._rendered:
            self._worker.push(self.mic.render(self._rendered, upto))
            self._rendered = upto
        if not self._realtime:
            self._worker.settle()
        while self._announced < len(self.phrases) and self.phrases[self._announced].end_ns <= now:
            self._announce(self.phrases[self._announced])

    def _react(self, now: int) -> None:
        spoken = self.world.spoken
        cue = self.settings.repeat_cue.lower()
        while self._spoken_seen < len(spoken):
            t, text, _prio = spoken[self._spoken_seen]
            self._spoken_seen += 1
            if not cue or cue not in text.lower():
                continue
            said = [p for p in self.phrases if p.end_ns <= t and t - p.end_ns <= REPEAT_WINDOW_S * 1e9]
            if not said:
                continue
            last = said[-1]
            if not last.repeated and last.repeat < self.settings.repeats:
                last.repeated = True
                start = max(now, t + int(self.settings.repeat_delay_s * 1e9))
                first = last.start_ns if last.first_start_ns is None else last.first_start_ns
                self._say(last.text, start, last.repeat + 1, first)
                self.phrases.sort(key=lambda p: p.start_ns)

    def _poll_audio(self, now: int) -> list[Utterance]:
        err = self._worker.error
        if err is not None:
            self._worker.error_reported = True
            raise err
        out = []
        for d in self._worker.take_due(now):
            out.append(d.utterance)
            phrase = self._phrase_of(d.start_ns, d.end_ns)
            rec = self._heard_record(d.utterance, now, d.deliver_ns, d.start_ns, d.cpu_ns, d.decided_ns)
            (phrase.heard if phrase is not None else self.unmatched).append(rec)
        return out

    def _phrase_of(self, start_ns: int, end_ns: int) -> Phrase | None:
        best, best_overlap = None, 0
        for p in self.phrases:
            overlap = min(end_ns, p.end_ns) - max(start_ns, p.start_ns)
            if overlap > best_overlap:
                best, best_overlap = p, overlap
        return best

    # ------------------------------------------------------------- the record (for the report)
    def _s(self, t_ns: int | None) -> float | None:
        return None if t_ns is None else round((t_ns - self.world.t0_ns) / 1e9, 4)

    def _heard_record(self, utt: Utterance, poll_ns: int, ready_ns: int, start_ns=None, cpu_ns=None,
                      decided_ns=None) -> dict:
        return {"text": utt.text, "confidence": round(utt.confidence, 3), "speech_start_s": self._s(start_ns),
                "speech_end_s": self._s(utt.t_ns), "decided_s": self._s(decided_ns), "recognised_s": self._s(ready_ns),
                "polled_s": self._s(poll_ns), "decode_cpu_ms": None if cpu_ns is None else round(cpu_ns / 1e6, 3)}

    def _announce(self, p: Phrase) -> None:
        self._announced += 1
        self.world.event("user-says", text=p.text, repeat=p.repeat, start_s=self._s(p.start_ns),
                         t_s=self._s(p.end_ns))

    def phrase_log(self) -> dict:
        """What the user said and what came of it, sim seconds from the world's t0: per phrase
        {text, repeat, start_s, first_start_s (of the scripted phrase a repeat repeats),
        end_s (true end of speech), heard: [{text, confidence,
        speech_start_s, speech_end_s (the endpointer's), decided_s (the endpointer closed the
        segment), recognised_s (the result was ready), polled_s (the robot's poll that
        returned it), decode_cpu_ms}]}; unmatched: results that overlap no phrase."""
        return {"path": "recogniser" if self.recognise else "text",
                "phrases": [{"text": p.text, "repeat": p.repeat, "start_s": self._s(p.start_ns),
                             "first_start_s": self._s(p.start_ns if p.first_start_ns is None else p.first_start_ns),
                             "end_s": self._s(p.end_ns), "heard": list(p.heard)}
                            for p in self.phrases if p.end_ns <= self.world.t_ns],
                "unmatched": list(self.unmatched)}
