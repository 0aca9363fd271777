"""How much a decode slows the robot's loop thread. Run it with the robot's grammar as
`python -m robotapp.interaction.voice_eval --loop-stall` (hal knows no commands).

The main thread counts loop iterations (a stand-in for the fixed-rate loop's Python work)
while utterances are decoded three ways, and prints its iteration rate during the decodes as
a fraction of its rate alone (measured just before and just after each mode, averaged; the
modes interleaved over --rounds, medians at the end):

- in-process: Recognizer.decode_segment in a thread of this process (the old backend);
- child: the same segments through DecoderProcess (the recogniser's child process);
- backend: the whole PocketsphinxSpeechIn (capture thread, endpointer, decode thread, child)
  on a stream paced at real time, utterances separated by noise.

A benchmark, not a test: the figures depend on the machine and its load.
"""
from __future__ import annotations

import io
import json
import threading
import time

import numpy as np

TEXTS = ("where am i", "turn left", "battery", "stop")


def _utterance(text: str, rng: np.random.Generator) -> np.ndarray:
    from hal.linux.speech.say import synthesise_16k
    x = synthesise_16k(text, "en-us", 160, 50).astype(np.float64) * 0.05
    x = np.concatenate([np.zeros(8000), x, np.zeros(8000)])
    return np.clip(x + rng.normal(0, 100, len(x)), -32768, 32767).astype("<i2")


def _spin_rate(seconds: float) -> float:
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        n += 1
    return n / (time.perf_counter() - t0)


def _rate_while(work) -> tuple[float, float]:
    """Iterations per second of this thread while work() runs in another; and its wall time."""
    done = threading.Event()

    def run():
        try:
            work()
        finally:
            done.set()
    th = threading.Thread(target=run)
    n, t0 = 0, time.perf_counter()
    th.start()
    while not done.is_set():
        n += 1
    el = time.perf_counter() - t0
    th.join()
    return n / el, el


def _measure(name: str, work, solo_s: float) -> dict:
    before = _spin_rate(solo_s)
    rate, wall_s = _rate_while(work)
    after = _spin_rate(solo_s)
    solo = (before + after) / 2
    return {"mode": name, "loop_rate_ratio": round(rate / solo, 3), "work_wall_s": round(wall_s, 3),
            "solo_spread": round(abs(before - after) / solo, 3)}


def measure(phrases, rounds: int = 3, repeats: int = 3, solo_s: float = 1.0, print_row=print) -> dict:
    """Every mode `rounds` times, interleaved (a change in the machine's load hits every
    mode); each row printed as it is measured; returns mode -> median, min, max of the ratio."""
    from hal.board import BuildContext
    from hal.clocks import MonotonicClock
    from hal.linux.speech.decoder_proc import DecoderProcess
    from hal.linux.speech.listen import PocketsphinxSpeechIn, PocketsphinxSpeechInSettings
    from hal.linux.speech.recognizer import Recognizer
    rng = np.random.default_rng(0)
    clips = [_utterance(t, rng) for t in TEXTS]
    pcms = [c.tobytes() for c in clips]
    stream = np.concatenate(clips).tobytes()
    rec = Recognizer(phrases)
    child = DecoderProcess()
    child.set_phrases(phrases)

    def backend():
        dev = PocketsphinxSpeechIn(PocketsphinxSpeechInSettings(), BuildContext("<bench>", clock=MonotonicClock()),
                                   source=_Paced(stream), phrases=phrases)
        dev._thread.join()        # a finite source: the capture ends when all of it is decoded
        heard = dev.poll()
        dev.close()
        if len([u for u in heard if u.text]) < len(TEXTS) // 2:
            raise RuntimeError(f"the backend heard too little: {heard}")
    modes = {"in-process": lambda: [rec.decode_segment(p) for _ in range(repeats) for p in pcms],
             "child": lambda: [child.decode(p) for _ in range(repeats) for p in pcms],
             "backend (real-time stream)": backend}
    rows: dict[str, list[float]] = {m: [] for m in modes}
    try:
        for r in range(rounds):
            for name, work in modes.items():
                row = _measure(name, work, solo_s)
                rows[name].append(row["loop_rate_ratio"])
                print_row(json.dumps({"round": r, **row}))
    finally:
        child.close()
    return {name: {"loop_rate_ratio_median": float(np.median(v)), "min": min(v), "max": max(v), "rounds": len(v)}
            for name, v in rows.items()}


class _Paced(io.RawIOBase):
    """A byte stream that delivers 16 kHz int16 audio no faster than real time, as arecord."""

    def __init__(self, data: bytes):
        self.data, self.pos, self.t0 = data, 0, None

    def readable(self) -> bool:
        return True

    def read(self, n: int = -1) -> bytes:
        if self.t0 is None:
            self.t0 = time.perf_counter()
        chunk = self.data[self.pos:self.pos + n]
        self.pos += len(chunk)
        due = self.t0 + self.pos / 32000
        wait = due - time.perf_counter()
        if wait > 0:
            time.sleep(wait)
        return chunk
