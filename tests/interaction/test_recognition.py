"""A small, deterministic slice of the voice acceptance set (espeak-ng is deterministic and
the noise is seeded), through the real endpointer, decoder and parser, plus unit checks of
the recogniser's front end (resampler, segmenter pre-roll, noise reduction, confidence).
The full measurement is scripts/voice-eval; this guards against regressions."""
from __future__ import annotations

import numpy as np
import pytest

from robotapp.interaction import voice_eval as ve
from hal.linux.speech import recognizer as R


def _results(texts, expected):
    items = [ve.Item(t, e, "en-us", 50, 160, "pink", 25.0, seed=i) for i, (t, e) in enumerate(zip(texts, expected))]
    return ve.run(items)


CMD_TEXTS = ["stop", "turn left", "turn right", "where am i", "battery", "slow down", "speed up",
             "turn around", "repeat", "louder", "wait", "help"]
OOV_TEXTS = ["what time is it", "good morning", "call my daughter", "open the door", "the bus is late",
             "look at that dog", "it is raining", "pick up the bag"]


def test_commands_in_light_noise_are_recognised(espeak):
    from robotapp.interaction.commands import parse_command
    names = [parse_command(t, 1.0).name for t in CMD_TEXTS]
    results = _results(CMD_TEXTS, names)
    # the right phrase is the decoder's best path (before any threshold) ...
    top1 = np.mean([parse_command(r.text, 1.0, 0.0) is not None and parse_command(r.text, 1.0, 0.0).name == n
                    for r, n in zip(results, names)])
    assert top1 >= MIN_TOP1, [(r.item.text, r.text, round(r.confidence, 3)) for r in results]
    # ... and enough of them clear the application's threshold
    s = ve.score(results)
    assert s["command_rate"] >= MIN_RATE, s


def test_out_of_vocabulary_mostly_rejected(espeak):
    s = ve.score(_results(OOV_TEXTS, [None] * len(OOV_TEXTS)))
    assert s["oov_rate"] <= MAX_OOV, s


# Regression bounds, NOT the acceptance target (>= 0.97, <= 0.05), which this recogniser does
# not meet (hal/linux/speech/README.md). Measured on this slice when written (see the README):
# best path right 12/12, accepted right 8/12, OOV accepted 0/8 (was 10/12 and 7/8 before the
# rework). Bounds are those minus a margin. Tighten them as the recogniser improves; never
# loosen them to pass.
MIN_TOP1 = 0.9
MIN_RATE = 0.5
MAX_OOV = 0.25


def test_resampler_keeps_the_speech_band_and_stops_aliases():
    t = np.arange(22050) / 22050
    def tone(f):
        y = R.resample_to_16k((0.5 * np.sin(2 * np.pi * f * t)).astype(np.float32), 22050)
        return y, y[2000:14000].astype(float).std()
    y, rms = tone(1000)
    assert len(y) == 16000 and y.dtype == np.int16
    assert rms == pytest.approx(0.5 * 32767 / np.sqrt(2), rel=0.01)
    assert tone(9000)[1] < 30          # 9 kHz would fold to 7 kHz: it must be gone (< -50 dB)
    x = (np.arange(1000) % 7).astype(np.int16)
    assert np.array_equal(R.resample_to_16k(x, 16000), x)    # 16 kHz int16 passes untouched


def test_spectral_subtraction_lowers_steady_noise():
    rng = np.random.default_rng(0)
    n = 16000
    noise = rng.standard_normal(n) * 300
    tone = np.zeros(n)
    tone[6000:10000] = 3000 * np.sin(2 * np.pi * 440 * np.arange(4000) / 16000)
    out = R.spectral_subtract((noise + tone).astype(np.int16)).astype(float)
    # a mild subtraction by design: the noise floor is a low quantile of each bin (about a
    # quarter of its mean power for white noise), over-subtracted twice: ~2 dB off white noise
    assert out[:5000].std() < 0.9 * noise[:5000].std()             # noise-only part quieter
    assert out[7000:9000].std() == pytest.approx(tone[7000:9000].std(), rel=0.15)   # the tone kept


def test_segmenter_widens_the_segment_by_the_pre_roll():
    pytest.importorskip("pocketsphinx")
    from robotapp.interaction.voice_eval import synthesise
    try:
        speech = synthesise("battery", "en-us", 160, 50)
    except (OSError, RuntimeError):
        pytest.skip("espeak-ng is not installed")
    rng = np.random.default_rng(1)
    x = np.concatenate([np.zeros(16000), speech, np.zeros(16000)]) * 0.5 + rng.standard_normal(32000 + len(speech)) * 1e-3
    pcm = R.resample_to_16k(x.astype(np.float32), 16000).tobytes()
    tuning = R.RecognizerTuning()
    seg = R.StreamSegmenter(tuning)
    fb = seg.frame_bytes
    found = []
    for off in range(0, len(pcm) - fb + 1, fb):
        found += seg.feed(pcm[off:off + fb])
    found += seg.flush()
    assert len(found) == 1
    start_s, end_s, audio = found[0]
    assert 0.7 < start_s < 1.1                        # speech starts at 1.0 s
    got_s = len(audio) / 2 / 16000
    # the whole pre-roll; the post-roll up to what had been read when the end was declared
    # (the endpointer declares it about one window, 0.3 s, late)
    assert (end_s - start_s) + tuning.pre_roll_s + 0.2 <= got_s <= (end_s - start_s) + tuning.pre_roll_s + tuning.post_roll_s + 0.01
    assert len(audio) / 2 / 16000 >= len(speech) / 16000      # the whole word is in it


def test_confidence_is_a_monotonic_map_to_0_1():
    vals = [R.confidence_of(r) for r in (-1e9, -60, R.CONF_CENTRE, 0, 1e9)]
    assert vals == sorted(vals) and vals[0] == pytest.approx(0, abs=1e-9) and vals[-1] == pytest.approx(1)
    assert R.confidence_of(R.CONF_CENTRE) == pytest.approx(0.5)
