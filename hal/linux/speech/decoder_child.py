"""The recogniser's child process: `python -m hal.linux.speech.decoder_child`.

pocketsphinx holds Python's GIL while it decodes, so a decode in the robot's process stalls
its fixed-rate loop (README.md here: the loop ran at about a quarter of its rate during each
decode). This process owns the Recognizer (noise reduction, grammar pass, phone-loop
confidence) and answers one framed request at a time on stdin/stdout (frames.py). It exits
when its stdin closes, so it never outlives the robot's process.
"""
from __future__ import annotations

import json
import logging
import os
import signal
import sys
import time

from hal.linux.speech import frames


def _reply(out, kind: bytes, obj: dict) -> None:
    out.write(frames.pack(kind, json.dumps(obj).encode()))
    out.flush()


def serve(inp, out) -> int:
    from hal.linux.speech.recognizer import Recognizer, RecognizerTuning
    rec: Recognizer | None = None
    tuning: RecognizerTuning | None = None
    while True:
        frame = frames.read_blocking(inp)
        if frame is None or frame[0] == b"Q":
            return 0
        kind, payload = frame
        try:
            if kind == b"C":
                cfg = json.loads(payload)
                new_tuning = RecognizerTuning(**cfg["tuning"])
                if rec is None or new_tuning != tuning:
                    rec, tuning = Recognizer(cfg["phrases"], new_tuning), new_tuning
                else:
                    rec.set_phrases(cfg["phrases"])
                _reply(out, b"K", {"pid": os.getpid()})
            elif kind == b"D":
                (req_id,) = frames.ID.unpack_from(payload)
                if rec is None:
                    raise RuntimeError("decode before configure")
                cpu0 = time.process_time()
                text, conf = rec.decode_segment(payload[frames.ID.size:])
                _reply(out, b"R", {"id": req_id, "text": text, "confidence": conf,
                                   "cpu_s": time.process_time() - cpu0})
            else:
                raise RuntimeError(f"unknown request kind {kind!r}")
        except (ValueError, TypeError, KeyError) as exc:     # a bad grammar or request: the caller's error
            _reply(out, b"X", {"kind": "value", "message": str(exc)})
        except Exception as exc:                              # anything else: the parent restarts us
            _reply(out, b"X", {"kind": "error", "message": f"{type(exc).__name__}: {exc}"})


def main() -> int:
    # Ctrl-C in a terminal reaches the whole process group; the robot's process shuts down
    # in order and closes our stdin, so we ignore it instead of dying first.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    logging.basicConfig(level=logging.WARNING, format="recogniser child: %(message)s")
    # The protocol gets a private copy of stdout; fd 1 becomes stderr, so a stray print in a
    # library can never corrupt a frame.
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    inp = os.fdopen(os.dup(0), "rb")
    try:
        return serve(inp, out)
    except (frames.FrameError, BrokenPipeError):
        return 0          # the parent went away: nothing to answer


if __name__ == "__main__":
    sys.exit(main())
