"""`robotapp voice --wav FILE [--board FILE]`: decode a WAV file with the robot's recogniser
and print the recognised command as one JSON line: {"text", "command", "confidence"},
command null when rejected. For tests and for tuning on real recordings.

The board, when given, supplies the recogniser's endpointer settings (a [speech_in] section
with driver "pocketsphinx") and the confidence threshold ([interaction] min_confidence).
"""
from __future__ import annotations

import json
import sys
import wave

import numpy as np

from hal.errors import ConfigError


def add_arguments(p) -> None:
    p.add_argument("--wav", required=True, help="a PCM WAV file (any rate, mono or stereo, 16 bit)")
    p.add_argument("--board", default=None, help="board file whose speech_in and interaction settings to use")


def read_wav(path: str) -> tuple[np.ndarray, int]:
    with wave.open(path, "rb") as w:
        if w.getsampwidth() != 2:
            raise ValueError(f"{path}: expected 16-bit PCM, got {8 * w.getsampwidth()}-bit")
        rate, channels = w.getframerate(), w.getnchannels()
        data = np.frombuffer(w.readframes(w.getnframes()), "<i2")
    if channels > 1:
        data = data.reshape(-1, channels).mean(axis=1)
    return data, rate


def main(args) -> int:
    from hal.linux.speech.recognizer import RecognizerTuning, decode_pcm
    from robotapp.interaction.commands import grammar_phrases, parse_command
    from robotapp.interaction.params import InteractionConfig
    tuning, threshold = RecognizerTuning(), InteractionConfig().min_confidence
    if args.board:
        from robotapp.config import load_board
        try:
            config = load_board(args.board)
        except ConfigError as exc:
            print(f"robotapp voice: {exc}", file=sys.stderr)
            return 2
        threshold = config.interaction.min_confidence
        s = config.settings("speech_in")
        if hasattr(s, "tuning"):
            tuning = s.tuning()
    try:
        samples, rate = read_wav(args.wav)
    except (OSError, EOFError, ValueError, wave.Error) as exc:
        print(f"robotapp voice: cannot read {args.wav}: {exc}", file=sys.stderr)
        return 2
    try:
        text, conf = decode_pcm(samples, rate, grammar_phrases(), tuning)
    except ImportError as exc:
        print(f"robotapp voice: pocketsphinx is not installed: {exc}", file=sys.stderr)
        return 1
    cmd = parse_command(text, conf, threshold)
    print(json.dumps({"text": text, "command": cmd.name if cmd else None, "confidence": round(conf, 4)}))
    return 0
