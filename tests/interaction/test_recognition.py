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


# ---------------------------------------------------------------- the front end and adaptation

def _noisy_pcm(text, seed, voice="en-us", speed=160):
    x = ve.render(ve.Item(text, None, voice, 50, speed, "pink", 20.0, seed))
    return R.resample_to_16k(x, ve.SR)


def _decode(d, feed):
    d.start_utt()
    feed()
    d.end_utt()
    lm = d.get_logmath()
    return [(s.word, s.start_frame, s.end_frame, round(lm.log(s.ascore)) if s.ascore > 0 else None) for s in d.seg()]


def test_feature_settings_need_a_model_directory():
    pytest.importorskip("pocketsphinx")
    from pocketsphinx import Decoder
    from hal.linux.speech.model import model_dir_with
    # pocketsphinx ignores front-end keyword arguments (feat.params wins) ...
    assert Decoder(lm=None, loglevel="FATAL", remove_noise=False).config["remove_noise"] is True
    # ... so a setting needs a model directory whose feat.params has it
    assert Decoder(lm=None, loglevel="FATAL", hmm=model_dir_with({"remove_noise": "no"})).config["remove_noise"] is False
    assert R.RecognizerTuning(remove_noise=False).decoder_kwargs()["hmm"] == model_dir_with({"remove_noise": "no"})


def test_numpy_cepstra_are_the_decoders_own(espeak):
    """features.py against pocketsphinx's front end (without its noise removal): the same
    words, word boundaries and acoustic scores from the cepstra as from the audio."""
    from pocketsphinx import Decoder
    from hal.linux.speech import features as F
    from hal.linux.speech.model import default_model_dir, model_dir_with
    d = Decoder(lm=None, loglevel="FATAL", bestpath=False, hmm=model_dir_with({"remove_noise": "no"}))
    d.add_jsgf_string("c", R.build_jsgf(["turn left", "battery", "where am i", "stop"]))
    d.activate_search("c")
    fe = F.read_feat_params(default_model_dir())
    for text, seed in (("turn left", 1), ("where am i", 3)):
        pcm = _noisy_pcm(text, seed)
        want = _decode(d, lambda: d.process_raw(pcm.tobytes(), full_utt=True))
        got = _decode(d, lambda: d.process_cep(F.cepstra(pcm, fe).tobytes(), full_utt=True))
        assert [w for w, *_ in want if w not in ("<sil>", "(NULL)")] == text.split()
        assert got == want


def test_model_files_read_as_the_decoder_uses_them():
    pytest.importorskip("pocketsphinx")
    from hal.linux.speech.model import AcousticModel
    m = AcousticModel.load()
    n_cb, n_f, n_d, L = m.means.shape
    assert (n_f, L) == (3, 13) and n_cb == len(m.ciphones) and "SIL" in m.ciphones
    w = np.exp(m.logw).sum(axis=1)      # mixture weights of every senone sum to 1 (8-bit quantised)
    assert 0.85 < w.min() and w.max() < 1.01


def test_transform_file_round_trip_and_identity_changes_nothing(espeak, tmp_path):
    from hal.linux.speech.adapt import MllrTransform, check_transform
    rng = np.random.default_rng(0)
    t = MllrTransform(np.eye(13)[None].repeat(3, 0) + 0.01 * rng.standard_normal((3, 13, 13)),
                      rng.standard_normal((3, 13)), np.ones((3, 13)))
    t.write(str(tmp_path / "t.txt"))
    back = check_transform(str(tmp_path / "t.txt"))
    assert np.allclose(back.A, t.A, atol=1e-7) and np.allclose(back.b, t.b, atol=1e-7)
    MllrTransform.identity(3, 13).write(str(tmp_path / "id.txt"))
    phrases = ["turn left", "battery", "stop"]
    plain = R.Recognizer(phrases)
    ident = R.Recognizer(phrases, R.RecognizerTuning(mllr_path=str(tmp_path / "id.txt")))
    pcm = _noisy_pcm("battery", 2)
    a, b = plain.segments(pcm), ident.segments(pcm)
    assert [(s.text, round(s.confidence, 6)) for s in a] == [(s.text, round(s.confidence, 6)) for s in b]


def test_bad_transform_files_are_refused(tmp_path):
    pytest.importorskip("pocketsphinx")
    from hal.linux.speech.adapt import check_transform
    from hal.linux.speech.listen import PocketsphinxSpeechInSettings
    (tmp_path / "short.txt").write_text("1\n3\n13\n1 0 0\n")
    (tmp_path / "nan.txt").write_text("1\n1\n2\n1 0 0 nan\n0 0\n1 1\n")
    for name, why in (("missing.txt", "no such file"), ("short.txt", "truncated"), ("nan.txt", "shape")):
        with pytest.raises(ValueError, match=why):
            check_transform(str(tmp_path / name))
    with pytest.raises(ValueError, match="no such file"):      # at board load, not at the first utterance
        PocketsphinxSpeechInSettings(speaker_transform=str(tmp_path / "missing.txt"))
    with pytest.raises(FileNotFoundError, match="does not exist"):
        R.RecognizerTuning(mllr_path=str(tmp_path / "missing.txt")).decoder_kwargs()


def test_enrolment_fits_the_speaker_better_and_is_loadable(espeak, tmp_path):
    """A few enrolment utterances of one voice: the second round's frames fit the adapted
    model better than the first round's fitted the original one, and the decoder loads it."""
    from hal.linux.speech.adapt import check_transform, enrol
    texts = ["turn left", "battery", "where am i", "stop", "slow down", "turn around"]
    recs = [(_noisy_pcm(t, 50 + i, voice="en-gb-x-rp", speed=170), t) for i, t in enumerate(texts)]
    recs.append((np.zeros(16000, dtype=np.int16), "stop"))        # silence: no segment, skipped
    out = str(tmp_path / "user.mllr")
    res = enrol(recs, R.RecognizerTuning(), out)
    assert res.utterances == 7 and 4 <= res.aligned <= 6 and res.frames > 100
    assert res.loglik_per_frame[1] > res.loglik_per_frame[0]
    t = check_transform(out)
    assert not np.allclose(t.A, np.eye(13)[None].repeat(3, 0))
    rec = R.Recognizer(texts, R.RecognizerTuning(mllr_path=out))
    assert rec.segments(_noisy_pcm("battery", 99, voice="en-gb-x-rp", speed=130))


def test_enrolment_with_nothing_usable_is_an_error(espeak, tmp_path):
    from hal.linux.speech.adapt import enrol
    with pytest.raises(ValueError, match="aligned"):
        enrol([(np.zeros(16000, dtype=np.int16), "stop")], R.RecognizerTuning(), str(tmp_path / "x"))
    assert not (tmp_path / "x").exists()
