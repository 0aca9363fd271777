"""Offline command recognition with pocketsphinx: a JSGF grammar of whole phrases, and
pocketsphinx's voice activity endpointer to cut the audio into utterances.

The pipeline, per utterance (see README.md here for the measurements behind each step):

1. Endpointing (pocketsphinx Endpointer, WebRTC-style VAD). The segment handed to the decoder
   is widened by `pre_roll_s` before the detected start and `post_roll_s` after the end: the
   VAD's decision lags and trims weak onsets and codas ("halt", "stop"), and the extra
   noise-only frames give the noise estimate and the batch CMN something to work with.
2. Noise reduction: magnitude spectral subtraction with the noise spectrum taken as a
   low quantile of each frequency bin over the segment (no training, nothing voice-specific).
3. Grammar pass: the FSG search over a flat alternative of whole phrases, with batch CMN
   (the model's feat.params) over the whole segment, and `bestpath=False`: the lattice
   best-path step of pocketsphinx 5 returns partial, non-final paths ("turn", "why") for FSG
   searches and cost 8-10 points of accuracy here. When the user has enrolled, both passes
   load their speaker transform (`mllr_path`, adapt.py).
4. Rejection (the confidence): a second pass over the same segment with the free phone loop
   (allphone search with the model's phonetic trigram). For each word of the grammar
   hypothesis, the acoustic log-likelihood ratio per frame between the word's frames on the
   grammar path and the same frames on the free phone path; the utterance's score is the
   worst word (an out-of-vocabulary phrase forced onto a command almost always has one word
   that fits badly). The score is mapped to 0..1 with a logistic whose centre and slope were
   set on the `tune` voices only (`CONF_CENTRE`, `CONF_SCALE`).

The decoder's own posterior (hyp.prob) is not used: over a small grammar it does not separate
right from wrong. A phone loop inside the grammar (<garbage> = <phone>+) is the textbook
filler model but made the FSG search 10-80 s per utterance; the separate allphone pass costs
about as much as the grammar pass.

pocketsphinx is imported inside the functions, so this module imports on any PC.
"""
from __future__ import annotations

import logging
import math
import os
import threading
from dataclasses import dataclass

import numpy as np

log = logging.getLogger("hal.linux.speech")

SAMPLE_RATE_HZ = 16000   # the en-us model's -samprate; everything is resampled to it
FRAME_RATE = 100         # decoder frames per second (-frate)

# Confidence = logistic((worst-word log-likelihood ratio per frame - CONF_CENTRE) / CONF_SCALE).
# Set with scripts/voice-eval --split tune only (see README.md); the ratio is in pocketsphinx's
# log units (logmath base 1.0001, after its score shift).
CONF_CENTRE = -24.0
CONF_SCALE = 4.0


@dataclass(frozen=True)
class RecognizerTuning:
    """Decoder knobs; change them only with scripts/voice-eval --split tune."""
    vad_mode: int = 1              # Endpointer aggressiveness 0 (loose) .. 3 (strict)
    vad_window_s: float = 0.3      # endpointer decision window
    vad_ratio: float = 0.9         # fraction of the window that must agree to switch
    max_utterance_s: float = 6.0   # a longer segment is cut: commands are short
    pre_roll_s: float = 0.5        # audio kept before the endpointer's speech start
    post_roll_s: float = 0.3       # and after its speech end
    denoise: bool = True           # spectral subtraction before decoding
    topn: int = 16                 # Gaussians scored per codebook (model default 4)
    grammar_beam: float = 1e-64    # beam/pbeam of the grammar pass (default 1e-48): wider finds
    grammar_wbeam: float = 1e-48   # the right phrase more often in noise; the phone pass keeps
                                   # the defaults, it only needs a good path, not the best
    remove_noise: bool = True      # the front end's own noise removal (feat.params -remove_noise)
    mllr_path: str = ""            # the user's speaker transform (adapt.py), "" for none

    def decoder_kwargs(self) -> dict:
        """The acoustic-model arguments both passes share. Front-end settings need a model
        directory of their own: pocketsphinx ignores them as Decoder arguments (model.py)."""
        from hal.linux.speech.model import model_dir_with
        kw = {"hmm": model_dir_with(None if self.remove_noise else {"remove_noise": "no"})}
        if self.mllr_path:
            if not os.path.isfile(self.mllr_path):
                # not ValueError (the grammar's error): in the child this is a recogniser that
                # cannot start, a device fault the robot stops for (the board check missed it)
                raise FileNotFoundError(f"speaker transform {self.mllr_path} does not exist")
            kw["mllr"] = self.mllr_path
        return kw


def _word(phrase_word: str) -> str:
    return phrase_word.replace("'", "")


def build_jsgf(phrases) -> str:
    """The JSGF text of the command grammar: one public rule, one alternative per phrase."""
    clean = sorted({" ".join(_word(w) for w in p.lower().split()) for p in phrases if p.strip()})
    if not clean:
        raise ValueError("the grammar needs at least one phrase")
    return "#JSGF V1.0;\ngrammar robot;\n" f"public <command> = {' | '.join(clean)};\n"


def resample_to_16k(samples: np.ndarray, rate_hz: int) -> np.ndarray:
    """Mono int16 (or float in -1..1) at any rate -> int16 at 16 kHz. Band-limited
    (windowed-sinc) interpolation in NumPy, so no resampling library is needed: for rates
    above 16 kHz the kernel low-passes at 0.45 x 16 kHz so nothing folds into the speech band."""
    x = np.asarray(samples)
    if x.ndim == 2:
        x = x.mean(axis=1)
    x = x.astype(np.float64)
    if np.issubdtype(np.asarray(samples).dtype, np.floating):
        x = x * 32767.0
    if rate_hz != SAMPLE_RATE_HZ:
        x = _sinc_resample(x, rate_hz, SAMPLE_RATE_HZ)
    return np.clip(np.round(x), -32768, 32767).astype(np.int16)


def _sinc_resample(x: np.ndarray, rate_in: int, rate_out: int, half_taps: int = 16) -> np.ndarray:
    n_out = int(len(x) * rate_out / rate_in)
    if n_out == 0 or len(x) == 0:
        return np.zeros(n_out)
    ratio = rate_out / rate_in
    cutoff = min(1.0, ratio) * 0.9      # of the input Nyquist
    width = int(math.ceil(half_taps / min(1.0, ratio)))
    pos = np.arange(n_out) / ratio      # output sample times in input samples
    base = np.floor(pos).astype(np.int64)
    out = np.zeros(n_out)
    for k in range(-width + 1, width + 1):
        idx = base + k
        d = pos - idx
        w = cutoff * np.sinc(cutoff * d) * (0.5 + 0.5 * np.cos(np.pi * np.clip(d / width, -1, 1)))
        valid = (idx >= 0) & (idx < len(x))
        out[valid] += w[valid] * x[idx[valid]]
    return out


def spectral_subtract(pcm16: np.ndarray, over: float = 2.0, floor: float = 0.1, quantile: float = 0.2) -> np.ndarray:
    """Magnitude spectral subtraction (32 ms Hann frames, 8 ms hop, overlap-add). The noise
    power of each bin is its `quantile` over the segment, which the pre-roll makes mostly
    noise; the gain never falls below `floor` so the residual stays smooth."""
    x = np.asarray(pcm16, dtype=np.float64)
    n, hop = 512, 128
    if len(x) < 2 * n:
        return np.asarray(pcm16, dtype=np.int16)
    win = np.hanning(n)
    pad = np.concatenate([np.zeros(n), x, np.zeros(n)])
    n_frames = (len(pad) - n) // hop + 1
    idx = np.arange(n)[None, :] + hop * np.arange(n_frames)[:, None]
    spec = np.fft.rfft(pad[idx] * win, axis=1)
    power = np.abs(spec) ** 2
    noise = np.quantile(power, quantile, axis=0)
    gain = np.sqrt(np.maximum(1.0 - over * noise / (power + 1e-12), floor ** 2))
    frames = np.fft.irfft(spec * gain, n, axis=1) * win
    out = np.zeros(len(pad))
    np.add.at(out, idx, frames)
    norm = np.zeros(len(pad))
    np.add.at(norm, idx, np.broadcast_to(win ** 2, idx.shape))
    out = out[n:n + len(x)] / np.maximum(norm[n:n + len(x)], 1e-3)
    return np.clip(np.round(out), -32768, 32767).astype(np.int16)


@dataclass(frozen=True)
class Segment:
    start_s: float    # in the stream's time
    end_s: float
    text: str         # "" when nothing was decoded
    confidence: float


class StreamSegmenter:
    """The endpointer over a stream of 16 kHz int16 frames, keeping enough history to hand
    out each speech segment widened by the pre- and post-roll. feed() returns the finished
    segments as (start_s, end_s, pcm bytes); flush() ends the stream."""

    def __init__(self, tuning: RecognizerTuning):
        from pocketsphinx import Endpointer
        self.t = tuning
        self.ep = Endpointer(window=tuning.vad_window_s, ratio=tuning.vad_ratio, vad_mode=tuning.vad_mode,
                             sample_rate=SAMPLE_RATE_HZ)
        self.frame_bytes = self.ep.frame_bytes
        self._hist = bytearray()
        self._hist_start = 0          # sample index of _hist[0]
        self._read = 0                # samples fed so far
        self._start: float | None = None
        self._keep = int((tuning.pre_roll_s + tuning.vad_window_s + 0.5) * SAMPLE_RATE_HZ)
        self._max = int(tuning.max_utterance_s * SAMPLE_RATE_HZ)

    @property
    def read_s(self) -> float:
        return self._read / SAMPLE_RATE_HZ

    def _cut(self, start_s: float, end_s: float, stream_end: bool = False) -> tuple[float, float, bytes]:
        a = max(self._hist_start, int((start_s - self.t.pre_roll_s) * SAMPLE_RATE_HZ))
        b = self._read if stream_end else min(self._read, int((end_s + self.t.post_roll_s) * SAMPLE_RATE_HZ))
        b = min(b, a + self._max)
        pcm = bytes(self._hist[(a - self._hist_start) * 2:(b - self._hist_start) * 2])
        return start_s, end_s, pcm

    def _trim(self) -> None:
        # keep everything since the current speech start (minus pre-roll), else a short tail
        if self._start is not None:
            keep_from = int((self._start - self.t.pre_roll_s) * SAMPLE_RATE_HZ)
        else:
            keep_from = self._read - self._keep
        drop = keep_from - self._hist_start
        if drop > 0:
            del self._hist[: drop * 2]
            self._hist_start += drop

    def feed(self, frame: bytes) -> list[tuple[float, float, bytes]]:
        out = []
        self._hist += frame
        self._read += len(frame) // 2
        speech = self.ep.process(frame) if len(frame) == self.frame_bytes else self.ep.end_stream(frame)
        if speech is not None:
            if self._start is None:
                self._start = self.ep.speech_start
            if not self.ep.in_speech:
                out.append(self._cut(self._start, self.ep.speech_end))
                self._start = None
            elif (self._read - int(self._start * SAMPLE_RATE_HZ)) >= self._max:
                out.append(self._cut(self._start, self.read_s))       # too long: cut here
                self._start = self.read_s
        self._trim()
        return out

    def flush(self) -> list[tuple[float, float, bytes]]:
        if self._start is None:
            return []
        seg = self._cut(self._start, self.read_s, stream_end=True)
        self._start = None
        return [seg]


def prepare(pcm: bytes, tuning: RecognizerTuning) -> bytes:
    """An endpointed segment as the decoder gets it (noise reduction)."""
    if tuning.denoise:
        return spectral_subtract(np.frombuffer(pcm, "<i2")).tobytes()
    return pcm


def speech_segment(pcm16: np.ndarray, tuning: RecognizerTuning) -> bytes | None:
    """The longest endpointed segment of a recording, prepared as for decoding: the frames
    speaker adaptation is estimated on (adapt.py). None when there is no speech in it."""
    seg = StreamSegmenter(tuning)
    data = np.ascontiguousarray(pcm16, dtype="<i2").tobytes()
    found = []
    for off in range(0, len(data) - seg.frame_bytes + 1, seg.frame_bytes):
        found += seg.feed(data[off:off + seg.frame_bytes])
    found += seg.flush()
    found = [f for f in found if len(f[2]) >= 2 * SAMPLE_RATE_HZ // 10]
    if not found:
        return None
    return prepare(max(found, key=lambda f: len(f[2]))[2], tuning)


_FILLERS = ("<sil>", "<s>", "</s>", "(NULL)")


class Recognizer:
    """One pocketsphinx decoder with the command grammar and a phone loop. Not thread-safe:
    one owner (the recogniser child process, decoder_child.py, on the robot and in the sim;
    the caller of decode_pcm in tools); a lock guards against misuse. It holds the GIL while
    it decodes: never run it in the robot loop's process."""

    def __init__(self, phrases, tuning: RecognizerTuning | None = None):
        from pocketsphinx import Decoder, get_model_path
        self.tuning = tuning or RecognizerTuning()
        self._lock = threading.Lock()
        # lm=None: no n-gram model; the grammar is the only word search. bestpath=False: see
        # the module docstring. Partial-result notices would flood stderr: loglevel FATAL.
        t = self.tuning
        am = t.decoder_kwargs()
        self._decoder = Decoder(lm=None, samprate=SAMPLE_RATE_HZ, bestpath=False, topn=t.topn,
                                beam=t.grammar_beam, pbeam=t.grammar_beam, wbeam=t.grammar_wbeam,
                                loglevel="FATAL", **am)
        # a second decoder (same model, default beams) for the phone loop: beams are per decoder.
        # It gets the speaker transform too, so the likelihood ratio compares like with like.
        self._phones = Decoder(lm=None, samprate=SAMPLE_RATE_HZ, bestpath=False, topn=t.topn, loglevel="FATAL",
                               allphone=os.path.join(get_model_path(), "en-us-phone.lm.bin"), **am)
        self._logmath = self._decoder.get_logmath()
        self.set_phrases(phrases)

    def set_phrases(self, phrases) -> None:
        with self._lock:
            missing = sorted({_word(w) for p in phrases for w in p.lower().split()
                              if self._decoder.lookup_word(_word(w)) is None})
            if missing:
                raise ValueError(f"words not in the pronunciation dictionary: {', '.join(missing)}")
            self.phrases = tuple(phrases)
            self.jsgf = build_jsgf(self.phrases)
            self._decoder.add_jsgf_string("commands", self.jsgf)
            self._decoder.activate_search("commands")

    def prepare(self, pcm: bytes) -> bytes:
        return prepare(pcm, self.tuning)

    def segmenter(self) -> StreamSegmenter:
        return StreamSegmenter(self.tuning)

    def _log(self, p: float) -> float:
        # the Python API hands scores back as probabilities; undo it (0 = underflow)
        return self._logmath.log(p) if p > 0 else -1e9

    def _run(self, d, pcm: bytes):
        d.start_utt()
        d.process_raw(pcm, full_utt=True)
        d.end_utt()
        hyp = d.hyp()
        segs = [(s.word, s.start_frame, s.end_frame, self._log(s.ascore)) for s in d.seg()] if hyp is not None else []
        return hyp, segs, d.n_frames()

    def score(self, pcm: bytes) -> tuple[str, float]:
        """(hypothesis text, worst-word log-likelihood ratio per frame) of one segment."""
        if len(pcm) < 2 * SAMPLE_RATE_HZ // 10:       # under 0.1 s: nothing to decode
            return "", -1e9
        pcm = self.prepare(pcm)
        with self._lock:
            hyp, words, n = self._run(self._decoder, pcm)
            if hyp is None or not hyp.hypstr:
                return "", -1e9
            _, phones, _ = self._run(self._phones, pcm)
        # the free phone path's acoustic score, spread over its frames, cumulated
        per_frame = np.zeros(n + 2)
        for _, s, e, a in phones:
            if e >= s:
                per_frame[s:e + 1] += a / (e - s + 1)
        cum = np.concatenate([[0.0], np.cumsum(per_frame)])
        ratios = [(a - (cum[e + 1] - cum[s])) / (e - s + 1)
                  for w, s, e, a in words
                  if w not in _FILLERS and not w.startswith("+") and not w.startswith("[") and e >= s]
        # alternative pronunciations come back as "why(2)": the word is the same
        text = " ".join(w.split("(")[0] for w in hyp.hypstr.split())
        return text, (min(ratios) if ratios else -1e9)

    def decode_segment(self, pcm: bytes) -> tuple[str, float]:
        """Decode one endpointed segment of 16 kHz int16 PCM: (command text or "", confidence)."""
        text, ratio = self.score(pcm)
        if not text:
            return "", 0.0
        return text, confidence_of(ratio)

    def segments(self, pcm16: np.ndarray) -> list[Segment]:
        """Endpoint a whole 16 kHz int16 buffer and decode every speech segment in it."""
        seg = self.segmenter()
        data = np.ascontiguousarray(pcm16, dtype="<i2").tobytes()
        step = seg.frame_bytes
        found = []
        for off in range(0, len(data), step):
            frame = data[off:off + step]
            if len(frame) < step:
                break        # the endpointer needs whole frames; under 10 ms left over
            found += seg.feed(frame)
        found += seg.flush()
        out = []
        for start_s, end_s, pcm in found:
            text, conf = self.decode_segment(pcm)
            out.append(Segment(start_s, end_s, text, conf))
        return out


def confidence_of(ratio: float) -> float:
    """The worst-word likelihood ratio -> 0..1 (0.5 at CONF_CENTRE)."""
    z = (ratio - CONF_CENTRE) / CONF_SCALE
    return float(1.0 / (1.0 + math.exp(-max(-50.0, min(50.0, z)))))


_shared: dict[tuple, Recognizer] = {}


def decode_pcm(samples, rate_hz: int, phrases, tuning: RecognizerTuning | None = None) -> tuple[str, float]:
    """Recognise one utterance in a buffer of audio (any rate; int16 or float -1..1):
    (text, confidence), text "" when nothing in it is a command. For the sim and for tools:
    it goes through the same endpointer and decoder as the robot's microphone. When the
    buffer holds several speech segments, the first command found wins."""
    key = (tuple(phrases), tuning)
    rec = _shared.get(key)
    if rec is None:
        rec = _shared[key] = Recognizer(phrases, tuning)
    segs = rec.segments(resample_to_16k(samples, rate_hz))
    for seg in segs:
        if seg.text:
            return seg.text, seg.confidence
    return "", 0.0
