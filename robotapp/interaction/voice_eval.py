"""The voice acceptance test set and its measurement (scripts/voice-eval).

Utterances are synthesised with espeak-ng in several voices, speeds and pitches, padded with
noise and mixed with background noise (pink noise, babble of other voices, a low rumble) at
set signal-to-noise ratios, then decoded by the robot's own recogniser (endpointer + JSGF
decoder) and parsed by the robot's own command parser. Two figures:

- command recognition rate: command utterances whose parsed command is the right one;
- out-of-vocabulary acceptance: other phrases that came out as any command.

Voices are split in two: `tune` voices were used to set the recogniser's settings
and the confidence threshold, `eval` voices were not, and the acceptance figures are the
`eval` split. A real microphone and real people will be measured separately.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from dataclasses import dataclass

import numpy as np

from robotapp.interaction.commands import MIN_CONFIDENCE, PHRASES, grammar_phrases, parse_command

SR = 16000

# (voice, pitch 0..99) per split. Different accents, sexes and synthesiser variants.
VOICES = {
    "tune": [("en-us+m3", 45), ("en-gb+f3", 60), ("en-029", 50), ("en-gb-x-gbcwmd+m2", 40)],
    "eval": [("en-us", 50), ("en-us+f2", 65), ("en-gb-scotland+m5", 40), ("en-gb-x-rp+f4", 70),
             ("en-us-nyc+m7", 35), ("en-gb-x-gbclan", 50)],
}
SPEEDS_WPM = (130, 170, 210)
# (kind, SNR dB): every utterance gets one, in turn, so each voice and speed meets each.
NOISES = (("pink", 20.0), ("babble", 15.0), ("pink", 10.0), ("rumble", 10.0))

# Phrases that are not commands: everyday speech near a guide robot, and near misses that
# contain command words but are not a whole command phrase.
OOV_PHRASES = (
    "what time is it", "good morning", "hello there", "thank you very much", "excuse me",
    "is this the bus stop", "call my daughter", "i need a coffee", "open the door",
    "how are you today", "nice weather", "where is the station", "can you help me please",
    "turn on the light", "stop the music", "go home", "the bus is late", "left it at home",
    "right over there", "wait a minute please", "slow and steady", "battery charger",
    "i am fine", "see you later", "look at that dog", "my name is john", "cross the street",
    "the shop is closed", "one two three", "yes please", "no thanks", "what is that noise",
    "pick up the bag", "let me think", "it is raining", "sit down", "we are late",
    "what a lovely day", "have a good one", "walk the dog", "turn the page", "help yourself",
    "free parking", "the corridor is long", "where did you go", "hurry up", "be careful",
    "okay", "maybe later", "good night",
)


@dataclass(frozen=True)
class Item:
    text: str
    expected: str | None        # command name, None for out of vocabulary
    voice: str
    pitch: int
    speed_wpm: int
    noise: str
    snr_db: float
    seed: int


def have_espeak() -> bool:
    return shutil.which("espeak-ng") is not None


def synthesise(text: str, voice: str, speed_wpm: int, pitch: int) -> np.ndarray:
    """espeak-ng -> float32 mono at 16 kHz."""
    from hal.linux.speech.say import synthesise_16k
    return synthesise_16k(text, voice, speed_wpm, pitch).astype(np.float32) / 32768.0


def _pink(n: int, rng: np.random.Generator) -> np.ndarray:
    spec = np.fft.rfft(rng.standard_normal(n))
    f = np.arange(len(spec), dtype=np.float64)
    f[0] = 1.0
    x = np.fft.irfft(spec / np.sqrt(f), n)
    return x / (np.std(x) + 1e-12)


def _rumble(n: int, rng: np.random.Generator) -> np.ndarray:
    # traffic-like: brown noise (1/f^2) plus a low hum
    spec = np.fft.rfft(rng.standard_normal(n))
    f = np.arange(len(spec), dtype=np.float64)
    f[0] = 1.0
    x = np.fft.irfft(spec / f, n) + 0.3 * np.sin(2 * np.pi * 100 * np.arange(n) / SR)
    return x / (np.std(x) + 1e-12)


_BABBLE_TEXT = ("the shops on the high street open at nine and close late on thursdays",
                "she said the train was delayed again because of the weather up north",
                "we should meet for lunch next week if you are free on tuesday")
_babble_cache: dict[int, np.ndarray] = {}


def _babble(n: int, rng: np.random.Generator) -> np.ndarray:
    """Three other talkers at once (not the test voices' words), looped to length n."""
    if 0 not in _babble_cache:
        parts = [synthesise(t, v, 160, p) for t, (v, p) in
                 zip(_BABBLE_TEXT, (("en-us+f4", 60), ("en-gb+m6", 40), ("en-us+m1", 50)))]
        length = max(len(p) for p in parts)
        mix = sum(np.pad(p, (0, length - len(p)), mode="wrap") for p in parts)
        _babble_cache[0] = mix / (np.std(mix) + 1e-12)
    base = _babble_cache[0]
    start = int(rng.integers(0, len(base)))
    return np.resize(np.roll(base, -start), n)


def render(item: Item) -> np.ndarray:
    """The utterance in noise: 0.4-0.7 s before, 0.7 s after, mixed at the item's SNR."""
    rng = np.random.default_rng(item.seed)
    speech = synthesise(item.text, item.voice, item.speed_wpm, item.pitch)
    active = speech[np.abs(speech) > 0.02 * np.max(np.abs(speech)) + 1e-9]
    speech_rms = float(np.sqrt(np.mean(active ** 2))) if len(active) else 1e-3
    lead = int(rng.uniform(0.4, 0.7) * SR)
    sig = np.concatenate([np.zeros(lead), speech, np.zeros(int(0.7 * SR))])
    noise = {"pink": _pink, "babble": _babble, "rumble": _rumble}[item.noise](len(sig), rng)
    sig = sig + noise * speech_rms * 10 ** (-item.snr_db / 20)
    gain = rng.uniform(0.3, 0.9) / (np.max(np.abs(sig)) + 1e-9)   # varied recording level
    return (sig * gain).astype(np.float32)


def build_set(split: str, limit_phrases: int | None = None) -> list[Item]:
    """Every command phrase (all synonyms) and every OOV phrase, in every voice and speed of
    the split; noise conditions in turn."""
    commands = [(p, name) for name, phrases in PHRASES.items() for p in phrases]
    oov = [(p, None) for p in OOV_PHRASES]
    if limit_phrases is not None:
        # a spread-out subset (the tests): every k-th phrase
        commands = commands[:: max(1, len(commands) // limit_phrases)][:limit_phrases]
        oov = oov[:: max(1, len(oov) // limit_phrases)][:limit_phrases]
    items, k = [], 0
    for voice, pitch in VOICES[split]:
        for speed in SPEEDS_WPM:
            for text, expected in commands + oov:
                noise, snr = NOISES[k % len(NOISES)]
                items.append(Item(text, expected, voice, pitch, speed, noise, snr, seed=k))
                k += 1
    return items


@dataclass
class Result:
    item: Item
    text: str
    confidence: float
    decode_s: float = 0.0     # decode_pcm wall time (endpointer, both decoder passes)
    audio_s: float = 0.0      # length of the rendered clip


def run(items: list[Item], progress=None, tuning=None) -> list[Result]:
    from hal.linux.speech.recognizer import decode_pcm
    phrases = grammar_phrases()
    out = []
    for i, item in enumerate(items):
        audio = render(item)
        t0 = time.perf_counter()
        text, conf = decode_pcm(audio, SR, phrases, tuning)
        out.append(Result(item, text, conf, time.perf_counter() - t0, len(audio) / SR))
        if progress and i % 100 == 99:
            progress(f"{i + 1}/{len(items)}")
    return out


def score(results: list[Result], threshold: float = MIN_CONFIDENCE) -> dict:
    cmd = [r for r in results if r.item.expected is not None]
    oov = [r for r in results if r.item.expected is None]

    from robotapp.interaction.params import InteractionConfig
    stop_threshold = min(threshold, InteractionConfig().stop_min_confidence)

    def parsed(r):
        # the app's rule: stop and wait count at the lower stop threshold
        c = parse_command(r.text, r.confidence, 0.0)
        if c is None:
            return None
        return c.name if r.confidence >= (stop_threshold if c.name in ("stop", "wait") else threshold) else None

    right = sum(parsed(r) == r.item.expected for r in cmd)
    # the best path's command, before any threshold: what no confidence can improve on
    best_right = sum((c := parse_command(r.text, 1.0, 0.0)) is not None and c.name == r.item.expected for r in cmd)
    wrong = [r for r in cmd if parsed(r) != r.item.expected]
    accepted = [r for r in oov if parsed(r) is not None]
    times = np.array([r.decode_s for r in results]) if results else np.zeros(1)
    return {
        "threshold": threshold,
        "decode_s_mean": round(float(times.mean()), 3), "decode_s_p95": round(float(np.percentile(times, 95)), 3),
        "clip_s_mean": round(float(np.mean([r.audio_s for r in results])) if results else 0.0, 2),
        "command_utterances": len(cmd), "command_correct": right,
        "command_rate": round(right / max(1, len(cmd)), 4),
        "best_path_rate": round(best_right / max(1, len(cmd)), 4),
        "command_misrecognised": sum(parsed(r) is not None for r in wrong),
        "command_rejected": sum(parsed(r) is None for r in wrong),
        "oov_utterances": len(oov), "oov_accepted": len(accepted),
        "oov_rate": round(len(accepted) / max(1, len(oov)), 4),
        "errors": [(r.item.text, r.item.voice, r.item.speed_wpm, r.item.noise, r.text, round(r.confidence, 3))
                   for r in wrong[:15]],
        "oov_false_accepts": [(r.item.text, r.item.voice, r.text, round(r.confidence, 3)) for r in accepted[:15]],
    }


# Enrolment (speaker adaptation, hal/linux/speech/adapt.py): the user says the first two
# phrases of every command once, at set-up, in a quiet room; the robot is then used at
# other speeds and in all the noises. The protocol keeps enrolment and test apart.
ENROL_SPEED_WPM = 170
ENROL_NOISE = ("pink", 20.0)
ENROL_PHRASES_PER_COMMAND = 2


def enrolment_items(voice: str, pitch: int) -> list[Item]:
    noise, snr = ENROL_NOISE
    return [Item(p, name, voice, pitch, ENROL_SPEED_WPM, noise, snr, seed=100000 + i)
            for i, (name, p) in enumerate((n, p) for n, ps in PHRASES.items() for p in ps[:ENROL_PHRASES_PER_COMMAND])]


def run_enrolled(split: str, every: int, tuning, out_dir: str, progress=None) -> dict:
    """Per voice of the split: enrol, then decode that voice's utterances at the other speeds
    with and without the transform. Returns the speaker-independent and the adapted scores
    over the same test utterances, and each voice's enrolment figures."""
    import dataclasses
    import os
    from hal.linux.speech.adapt import enrol
    from hal.linux.speech.recognizer import RecognizerTuning, resample_to_16k
    tuning = tuning or RecognizerTuning()
    items = [it for it in build_set(split)[:: max(1, every)] if it.speed_wpm != ENROL_SPEED_WPM]
    base_all, adapted_all, voices = [], [], {}
    for voice, pitch in VOICES[split]:
        mine = [it for it in items if it.voice == voice]
        recs = [(resample_to_16k(render(it), SR), it.text) for it in enrolment_items(voice, pitch)]
        path = os.path.join(out_dir, f"mllr-{voice}.txt")
        t0 = time.monotonic()
        res = enrol(recs, tuning, path)
        enrol_s = time.monotonic() - t0
        base = run(mine, progress, tuning)
        adapted = run(mine, progress, dataclasses.replace(tuning, mllr_path=path))
        sb, sa = score(base), score(adapted)
        voices[voice] = {"enrolment": dataclasses.asdict(res), "enrol_s": round(enrol_s, 1),
                         "speaker_independent": {k: sb[k] for k in ("command_rate", "best_path_rate", "oov_rate")},
                         "adapted": {k: sa[k] for k in ("command_rate", "best_path_rate", "oov_rate")}}
        if progress:
            progress(f"{voice}: {voices[voice]}")
        base_all += base
        adapted_all += adapted
    return {"voices": voices, "speaker_independent": score(base_all), "adapted": score(adapted_all),
            "base": base_all, "adapted_results": adapted_all}


def dump(path: str, results: list[Result], label: str, append: bool = False) -> None:
    import dataclasses
    with open(path, "a" if append else "w") as f:
        for r in results:
            f.write(json.dumps({"label": label, **dataclasses.asdict(r.item), "heard": r.text,
                                "confidence": round(r.confidence, 4)}) + "\n")


def tuning_from(settings: list[str]):
    """["remove_noise=false", "topn=8"] -> a RecognizerTuning with those fields changed."""
    import dataclasses
    from hal.linux.speech.recognizer import RecognizerTuning
    base = RecognizerTuning()
    fields = {f.name: f for f in dataclasses.fields(base)}
    changes = {}
    for item in settings:
        key, sep, text = item.partition("=")
        if not sep or key not in fields:
            raise ValueError(f"--set {item!r}: expected KEY=VALUE with KEY one of {', '.join(fields)}")
        kind = type(getattr(base, key))
        if kind is bool:
            if text.lower() not in ("true", "false", "yes", "no", "1", "0"):
                raise ValueError(f"--set {item!r}: not a boolean")
            changes[key] = text.lower() in ("true", "yes", "1")
        else:
            changes[key] = kind(text)
    return dataclasses.replace(base, **changes)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="voice-eval", description=__doc__.split("\n\n")[0])
    ap.add_argument("--split", choices=sorted(VOICES), default="eval")
    ap.add_argument("--limit", type=int, default=None, help="phrases per class (a quick subset)")
    ap.add_argument("--every", type=int, default=1, help="only every N-th utterance (a quick subset while tuning)")
    ap.add_argument("--sweep", action="store_true", help="also score a range of confidence thresholds")
    ap.add_argument("--errors", action="store_true", help="list misrecognitions and false accepts")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a RecognizerTuning field for this run (e.g. remove_noise=false); repeatable")
    ap.add_argument("--dump", default=None, metavar="FILE",
                    help="write every result as a JSON line (utterance, decoded text, confidence) for analysis")
    ap.add_argument("--enrol", action="store_true",
                    help="speaker adaptation: per voice, enrol at one speed, test at the others, with and without")
    ap.add_argument("--enrol-dir", default=None, help="--enrol: where the transforms are written (default: a temp dir)")
    ap.add_argument("--loop-stall", action="store_true",
                    help="instead: how much decoding slows the robot's loop (hal/linux/speech/loop_stall.py)")
    ap.add_argument("--rounds", type=int, default=3, help="--loop-stall: times every mode is measured")
    args = ap.parse_args(argv)
    if not have_espeak():
        print("voice-eval: espeak-ng is not installed (apt-get install espeak-ng)", file=sys.stderr)
        return 2
    if args.loop_stall:
        from hal.linux.speech.loop_stall import measure
        for name, row in measure(grammar_phrases(), rounds=args.rounds, print_row=lambda r: print(r, flush=True)).items():
            print(json.dumps({"mode": name, **row}))
        return 0
    try:
        tuning = tuning_from(args.set)
    except ValueError as exc:
        print(f"voice-eval: {exc}", file=sys.stderr)
        return 2
    if args.enrol:
        import tempfile
        out_dir = args.enrol_dir or tempfile.mkdtemp(prefix="voice-enrol-")
        t0 = time.monotonic()
        got = run_enrolled(args.split, args.every, tuning, out_dir, progress=lambda s: print(s, file=sys.stderr))
        for key in ("speaker_independent", "adapted"):
            if not args.errors:
                got[key].pop("errors")
                got[key].pop("oov_false_accepts")
        if args.dump:
            dump(args.dump, got["base"], "speaker_independent")
            dump(args.dump, got["adapted_results"], "adapted", append=True)
        print(json.dumps({"split": args.split, "every": args.every, "settings": args.set, "transforms": out_dir,
                          "enrolment": {"speed_wpm": ENROL_SPEED_WPM, "noise": "%s@%gdB" % ENROL_NOISE,
                                        "phrases_per_command": ENROL_PHRASES_PER_COMMAND},
                          "voices": got["voices"], "speaker_independent": got["speaker_independent"],
                          "adapted": got["adapted"], "seconds": round(time.monotonic() - t0, 1)}, indent=1))
        if args.sweep:
            for th in (0.0, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7):
                a, b = score(got["base"], th), score(got["adapted_results"], th)
                print(f"threshold {th:.2f}: speaker-independent commands {a['command_rate']:.3f} oov {a['oov_rate']:.3f}"
                      f" | adapted commands {b['command_rate']:.3f} oov {b['oov_rate']:.3f}")
        return 0
    items = build_set(args.split, args.limit)[:: max(1, args.every)]
    t0 = time.monotonic()
    results = run(items, progress=lambda s: print(s, file=sys.stderr), tuning=tuning)
    elapsed = time.monotonic() - t0
    if args.dump:
        dump(args.dump, results, "run")
    summary = score(results)
    if not args.errors:
        summary.pop("errors")
        summary.pop("oov_false_accepts")
    summary.update(split=args.split, every=args.every, settings=args.set, voices=[v for v, _ in VOICES[args.split]], speeds_wpm=list(SPEEDS_WPM),
                   noises=[f"{k}@{s:g}dB" for k, s in NOISES], seconds=round(elapsed, 1))
    print(json.dumps(summary, indent=1))
    if args.sweep:
        for th in (0.0, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95):
            s = score(results, th)
            print(f"threshold {th:.2f}: commands {s['command_rate']:.3f}  oov accepted {s['oov_rate']:.3f}")
    ok = summary["command_rate"] >= 0.97 and summary["oov_rate"] <= 0.05
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
