"""The recogniser's child process (hal/linux/speech/decoder_proc.py, decoder_child.py): it
decodes as the in-process recogniser does, and a crashed, hung or broken child is a
DeviceError that the backend reports through poll() and recovers from by a restart."""
from __future__ import annotations

import io
import os
import signal
import stat
import sys

import numpy as np
import pytest

from hal.board import BuildContext
from hal.clocks import MonotonicClock
from hal.errors import DeviceError, DeviceTimeout
from hal.backoff import Backoff
from hal.linux.speech.decoder_proc import DecoderProcess
from tests.interaction.waiting import wait_until

PHRASES = ("stop", "turn left", "battery", "where am i")


def _pcm(text, seed=0):
    from robotapp.interaction.voice_eval import Item, render
    x = render(Item(text, None, "en-us", 50, 160, "pink", 25.0, seed))
    return (np.clip(x, -1, 1) * 32767).astype("<i2")


HANG_S = 20.0


@pytest.fixture
def child(espeak):
    # generous: a decode on a loaded 2-core machine can take seconds; the hang test shortens it
    d = DecoderProcess(hang_timeout_s=HANG_S)
    d.set_phrases(PHRASES)
    yield d
    d.close()


def test_child_decodes_as_the_in_process_recogniser(child):
    from hal.linux.speech.recognizer import Recognizer
    rec = Recognizer(PHRASES)
    for text, seed in (("turn left", 1), ("battery", 2)):
        pcm = _pcm(text, seed).tobytes()
        got = child.decode(pcm)
        want = rec.decode_segment(pcm)
        assert got.text == want[0] and got.confidence == pytest.approx(want[1])
        assert got.cpu_s > 0


def test_a_killed_child_is_a_device_error_and_a_restart_recovers(child):
    pcm = _pcm("battery").tobytes()
    first = child.decode(pcm)
    os.kill(child.pid, signal.SIGKILL)
    with pytest.raises(DeviceError, match="died during decode|not running"):
        child.decode(pcm)
    assert not child.alive()
    child.restart()
    again = child.decode(pcm)
    assert again.text == first.text and again.confidence == pytest.approx(first.confidence)
    assert child.starts == 2


def test_a_hung_child_is_killed_as_a_timeout(child):
    pid = child.pid
    os.kill(pid, signal.SIGSTOP)
    child.hang_timeout_s = 1.0
    with pytest.raises(DeviceTimeout, match="hung"):
        child.decode(_pcm("stop").tobytes())
    child.hang_timeout_s = HANG_S
    assert not child.alive()
    with pytest.raises(ProcessLookupError):      # killed and reaped, not left stopped
        os.kill(pid, 0)
    child.restart()
    assert child.decode(_pcm("stop").tobytes()).text == "stop"


def test_an_unknown_word_is_a_value_error_and_the_old_grammar_stays(child):
    with pytest.raises(ValueError, match="xyzzyq"):
        child.set_phrases(("stop", "xyzzyq now"))
    assert child.alive() and child.phrases == PHRASES
    assert child.decode(_pcm("where am i", 3).tobytes()).text == "where am i"


def _fake_child(tmp_path, body):
    prog = tmp_path / "fake-child"
    prog.write_text(f"#!{sys.executable}\nimport sys, time\n{body}\n")
    prog.chmod(prog.stat().st_mode | stat.S_IEXEC)
    return [str(prog)]


@pytest.mark.parametrize("body, match", [
    ("sys.exit(3)", "exit status 3"),
    ("sys.stdout.buffer.write(b'hello, world!!'); sys.stdout.flush(); time.sleep(30)", "frame of|garbage|start"),
    ("time.sleep(30)", "hung"),
])
def test_a_child_that_does_not_start_is_a_device_error(tmp_path, body, match):
    d = DecoderProcess(command=_fake_child(tmp_path, body), start_timeout_s=2.0)
    with pytest.raises(DeviceError, match=match):
        d.set_phrases(PHRASES)
    assert not d.alive()
    d.close()


def test_backoff_doubles_to_its_limit_and_resets():
    b = Backoff(0.5, 3.0)
    assert [b.failed() for _ in range(5)] == [0.5, 1.0, 2.0, 3.0, 3.0]
    b.reset()
    assert b.failed() == 0.5


# ----------------------------------------------------------- through the backend (poll)

class _Stream(io.RawIOBase):
    """Raw audio the test adds to while the backend reads it; reads block until data is there."""

    def __init__(self):
        import threading
        self._buf = bytearray()
        self._cv = threading.Condition()
        self.closed_ = False

    def add(self, data: bytes) -> None:
        with self._cv:
            self._buf += data
            self._cv.notify_all()

    def end(self) -> None:
        with self._cv:
            self.closed_ = True
            self._cv.notify_all()

    def readable(self):
        return True

    def read(self, n=-1):
        with self._cv:
            self._cv.wait_for(lambda: len(self._buf) >= n or self.closed_)
            out = bytes(self._buf[:n])
            del self._buf[:n]
            return out


def _backend(stream, decoder):
    from hal.linux.speech.listen import PocketsphinxSpeechIn, PocketsphinxSpeechInSettings
    return PocketsphinxSpeechIn(PocketsphinxSpeechInSettings(), BuildContext("<test>", clock=MonotonicClock()),
                                source=stream, phrases=PHRASES, decoder=decoder)


def _poll_until(dev, pred):
    heard, errors = [], []

    def step():
        try:
            heard.extend(dev.poll())
        except DeviceError as exc:
            errors.append(exc)
        return pred(heard, errors)
    assert wait_until(step), (heard, errors)
    return heard, errors


@pytest.mark.parametrize("how", ["crash", "hang"])
def test_backend_reports_a_dead_recogniser_then_restarts_it(espeak, how):
    stream = _Stream()
    dev = _backend(stream, DecoderProcess(hang_timeout_s=1.0))
    try:
        stream.add(_pcm("battery", 1).tobytes())
        heard, _ = _poll_until(dev, lambda h, e: any(u.text == "battery" for u in h))
        pid = dev.decoder.pid
        os.kill(pid, signal.SIGKILL if how == "crash" else signal.SIGSTOP)
        stream.add(_pcm("turn left", 2).tobytes())     # a hang shows at the next decode
        _, errors = _poll_until(dev, lambda h, e: bool(e))
        assert isinstance(errors[0], DeviceTimeout if how == "hang" else DeviceError)
        # poll keeps raising until a new child runs, then works again
        _poll_until(dev, lambda h, e: dev.decoder.alive() and dev.decoder.pid != pid and not dev._decoder_error)
        stream.add(_pcm("stop", 3).tobytes())
        heard, _ = _poll_until(dev, lambda h, e: any(u.text == "stop" for u in h))
        assert dev.decoder.starts == 2
    finally:
        stream.end()
        dev.close()
    assert not dev.decoder.alive()


def test_backend_keeps_retrying_a_child_that_cannot_start(tmp_path):
    stream = _Stream()
    dec = DecoderProcess(command=_fake_child(tmp_path, "sys.exit(5)"), start_timeout_s=2.0)
    dev = _backend(stream, dec)          # the grammar is set here: no exception, poll reports
    try:
        with pytest.raises(DeviceError, match="exit status 5"):
            dev.poll()
        assert wait_until(lambda: dec.starts >= 3)       # restarted with backoff, still failing
        with pytest.raises(DeviceError):
            dev.poll()
    finally:
        stream.end()
        dev.close()


def test_sim_recogniser_reports_a_dead_child_then_hears_again(espeak, tmp_path):
    """The sim's SpeechIn uses the same child: a killed child is an error at poll, the sim
    (virtual clock) waits for the restart, and the next phrase is heard; the one said to the
    dead child is dropped."""
    from hal.sim.devices import SimClock, SimClockSettings
    from hal.sim.speech import SimSpeechIn, SimSpeechInSettings
    from robotapp.interaction.commands import grammar_phrases
    from tests.sim.conftest import toml_dump
    from tests.sim.test_speech_sim import ROOM, TICK_NS
    path = tmp_path / "room.toml"
    path.write_text(toml_dump({**ROOM, "speech": [{"at_s": 0.5, "text": "go"}, {"at_s": 4.0, "text": "stop"}]}))
    ctx = BuildContext("test", options={"scenario": str(path)})
    ctx.clock = SimClock(SimClockSettings(), ctx)
    dev = SimSpeechIn(SimSpeechInSettings(), ctx)
    try:
        dev.set_phrases(grammar_phrases())
        os.kill(dev._worker._decoder.pid, signal.SIGKILL)
        heard, errors = [], []
        for _ in range(int(7.0 * 1e9 / TICK_NS)):
            ctx.clock.advance_ns(TICK_NS)
            try:
                heard += dev.poll()
            except DeviceError as exc:
                errors.append(exc)
        assert errors and "recogniser process" in str(errors[0])
        assert [u.text for u in heard] == ["stop"]
        assert dev._worker._decoder.starts == 2
    finally:
        dev.close()


def test_child_uses_the_speaker_transform_as_the_in_process_recogniser(espeak, tmp_path):
    """The tuning's transform reaches the child (its config travels as JSON) and decodes as
    in-process; a transform file that disappeared after the board check is a recogniser
    that cannot start (a DeviceError: the robot stops), not a crash."""
    from hal.linux.speech.adapt import MllrTransform
    from hal.linux.speech.recognizer import Recognizer, RecognizerTuning
    t = MllrTransform.identity(3, 13)
    t.b[0, 0] = 0.5                       # a mild cepstral offset: decoding must differ from none
    path = str(tmp_path / "user.mllr")
    t.write(path)
    tuning = RecognizerTuning(mllr_path=path)
    d = DecoderProcess(tuning, hang_timeout_s=5.0)
    try:
        d.set_phrases(PHRASES)
        pcm = _pcm("turn left", 1).tobytes()
        want = Recognizer(PHRASES, tuning).decode_segment(pcm)
        plain = Recognizer(PHRASES).decode_segment(pcm)
        got = d.decode(pcm)
        assert got.text == want[0] and got.confidence == pytest.approx(want[1])
        assert want[1] != pytest.approx(plain[1])      # the transform was applied
    finally:
        d.close()
    os.remove(path)
    gone = DecoderProcess(tuning, hang_timeout_s=5.0)
    try:
        with pytest.raises(DeviceError, match="does not exist"):
            gone.set_phrases(PHRASES)
    finally:
        gone.close()
