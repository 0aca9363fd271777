"""The parent side of the recogniser child (decoder_child.py): one child process, one request
at a time, every read and write with a deadline.

A child that exits, closes its pipe, answers garbage or misses a deadline (hung) is killed
and reported as a DeviceError; `restart()` starts a fresh one with the last grammar. Callers
run this from a worker thread: while it waits on the pipe it holds no GIL, so the robot's
loop runs at full rate during a decode.
"""
from __future__ import annotations

import dataclasses
import json
import logging
import os
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from hal.errors import DeviceError, DeviceTimeout
from hal.linux.speech import frames
from hal.linux.speech.recognizer import SAMPLE_RATE_HZ, RecognizerTuning

log = logging.getLogger("hal.linux.speech")

START_TIMEOUT_S = 60.0       # python + numpy + pocketsphinx + the model, on a slow SD card
HANG_TIMEOUT_S = 5.0         # a decode may take this plus the segment's length, then it is hung
CLOSE_WAIT_S = 2.0


@dataclass(frozen=True)
class DecodeResult:
    text: str            # "" when nothing was decoded
    confidence: float
    cpu_s: float         # the child's CPU time for this decode


def child_command() -> list[str]:
    return [sys.executable, "-m", "hal.linux.speech.decoder_child"]


def _child_env() -> dict:
    # the child imports hal from wherever this process did, installed or not
    root = str(Path(__file__).resolve().parents[3])
    env = dict(os.environ)
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


class DecoderProcess:
    """One recogniser in a child process. Thread-safe (one request at a time)."""

    def __init__(self, tuning: RecognizerTuning | None = None, role: str = "speech_in",
                 start_timeout_s: float = START_TIMEOUT_S, hang_timeout_s: float = HANG_TIMEOUT_S,
                 command: list[str] | None = None):
        self.tuning = tuning or RecognizerTuning()
        self.role = role
        self.start_timeout_s = start_timeout_s
        self.hang_timeout_s = hang_timeout_s
        self.command = command or child_command()
        self.phrases: tuple[str, ...] | None = None
        self._proc: subprocess.Popen | None = None
        self._reader: frames.FrameReader | None = None
        self._lock = threading.Lock()
        self._next_id = 0
        self.starts = 0                   # children started so far (the first one included)

    # ------------------------------------------------------------ state
    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    def alive(self) -> bool:
        proc = self._proc
        return proc is not None and proc.poll() is None

    # ------------------------------------------------------------ requests
    def set_phrases(self, phrases) -> None:
        """The grammar, now and for every restart. Starts the child if none runs. A phrase
        with a word the dictionary lacks raises ValueError; a child that fails, DeviceError."""
        with self._lock:
            before, self.phrases = self.phrases, tuple(phrases)
            try:
                if self.alive():
                    self._configure()
                else:
                    self._start()
            except ValueError:
                self.phrases = before          # the child keeps its previous grammar
                raise

    def restart(self) -> None:
        """Kill any child and start a new one with the last grammar (DeviceError if it fails)."""
        with self._lock:
            if self.phrases is None:
                raise DeviceError(self.role, "recogniser restart before the grammar was set")
            self._start()

    def decode(self, pcm: bytes) -> DecodeResult:
        """One endpointed segment of 16 kHz int16 PCM. DeviceError (the child is then dead)
        when the child dies, hangs or answers nonsense."""
        with self._lock:
            if not self.alive():
                raise DeviceError(self.role, "the recogniser process is not running")
            self._next_id += 1
            req = self._next_id
            audio_s = len(pcm) / 2 / SAMPLE_RATE_HZ
            kind, body = self._request(b"D", frames.ID.pack(req) + pcm, self.hang_timeout_s + audio_s, "decode")
            if kind != b"R":
                self._kill()
                raise DeviceError(self.role, f"recogniser answered a decode with {kind!r}: {body[:200]!r}")
            try:
                got = json.loads(body)
                if got["id"] != req:
                    raise ValueError(f"answer to request {got['id']}, expected {req}")
                return DecodeResult(str(got["text"]), float(got["confidence"]), float(got["cpu_s"]))
            except (ValueError, KeyError, TypeError) as exc:
                self._kill()
                raise DeviceError(self.role, f"recogniser answered garbage: {exc}") from None

    def close(self) -> None:
        with self._lock:
            proc = self._proc
            if proc is None:
                return
            try:
                if proc.poll() is None:
                    frames.write_all(proc.stdin.fileno(), frames.pack(b"Q"), time.monotonic() + 0.5)
            except (frames.FrameError, frames.FrameTimeout, OSError):
                pass
            self._kill(wait_s=CLOSE_WAIT_S)

    # ------------------------------------------------------------ the child
    def _start(self) -> None:
        self._kill()
        try:
            proc = subprocess.Popen(self.command, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                    env=_child_env(), close_fds=True)
        except OSError as exc:
            raise DeviceError(self.role, f"cannot start the recogniser process: {exc}") from None
        os.set_blocking(proc.stdin.fileno(), False)
        os.set_blocking(proc.stdout.fileno(), False)
        self._proc, self._reader = proc, frames.FrameReader(proc.stdout.fileno())
        self.starts += 1
        log.info("recogniser process %d started", proc.pid)
        self._configure(self.start_timeout_s)

    def _configure(self, timeout_s: float | None = None) -> None:
        cfg = {"phrases": list(self.phrases), "tuning": dataclasses.asdict(self.tuning)}
        kind, body = self._request(b"C", json.dumps(cfg).encode(), timeout_s or self.hang_timeout_s, "start")
        if kind == b"K":
            return
        message = _message(body)
        if kind == b"X" and message.get("kind") == "value":
            raise ValueError(message.get("message", "bad grammar"))
        self._kill()
        raise DeviceError(self.role, f"the recogniser process failed to start: {message.get('message', body[:200])}")

    def _request(self, kind: bytes, payload: bytes, timeout_s: float, what: str) -> tuple[bytes, bytes]:
        proc = self._proc
        deadline = time.monotonic() + timeout_s
        try:
            frames.write_all(proc.stdin.fileno(), frames.pack(kind, payload), deadline)
            return self._reader.read(deadline)
        except frames.FrameTimeout:
            pid = proc.pid
            self._kill()
            raise DeviceTimeout(self.role, f"the recogniser process {pid} hung ({what} took over {timeout_s:.1f} s); "
                                           "killed") from None
        except frames.FrameError as exc:
            rc = self._kill()
            raise DeviceError(self.role, f"the recogniser process died during {what} (exit status {rc}; {exc})") from None

    def _kill(self, wait_s: float = 0.0) -> int | None:
        proc, self._proc, self._reader = self._proc, None, None
        if proc is None:
            return None
        if wait_s > 0:
            try:
                proc.wait(timeout=wait_s)
            except subprocess.TimeoutExpired:
                pass
        if proc.poll() is None:
            proc.kill()
        try:
            rc = proc.wait(timeout=5)
        except subprocess.TimeoutExpired:     # unkillable (D state): leave it to the kernel
            rc = None
        for f in (proc.stdin, proc.stdout):
            try:
                f.close()
            except OSError:
                pass
        return rc


def _message(body: bytes) -> dict:
    try:
        got = json.loads(body)
        return got if isinstance(got, dict) else {"message": repr(got)}
    except ValueError:
        return {"message": repr(body[:200])}
