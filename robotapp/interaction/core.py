"""The interaction layer: what the user says to the robot, and what it says and vibrates back.

One speaker, one motor: messages go through a priority queue (safety over navigation over
information), never two at once, the same message not more often than a set interval.
Haptic patterns are stepped by the loop, one level per tick, so they stay on the loop's clock.
"""
from __future__ import annotations

import heapq
import logging
from dataclasses import dataclass

from hal.errors import DeviceError
from hal.interfaces import PRIORITY_INFO, PRIORITY_NAVIGATION, PRIORITY_SAFETY, Utterance
from robotapp.interaction.commands import Command, parse_command
from robotapp.interaction.patterns import PATTERNS

log = logging.getLogger("robotapp.interaction")

__all__ = ["Interaction", "PRIORITY_INFO", "PRIORITY_NAVIGATION", "PRIORITY_SAFETY"]


@dataclass(order=True)
class _Message:
    sort_key: tuple
    text: str
    priority: int
    key: str


class Interaction:
    def __init__(self, hal, config, emit):
        self.hal = hal
        self.config = config.interaction
        self.emit = emit                      # robot's event sink: emit(kind, **fields)
        self._queue: list[_Message] = []
        self._counter = 0
        self._last_said_ns: dict[str, int] = {}
        self.last_message = ""
        self._pattern = None
        self._pattern_start_ns = 0
        self._level = 0.0

    # -------------------------------------------------------------- in
    def hear(self, utterances: list[Utterance], now_ns: int) -> list[Command]:
        out = []
        for utt in utterances:
            cmd = parse_command(utt.text, utt.confidence)
            self.emit("heard", text=utt.text, confidence=round(utt.confidence, 3),
                      command=cmd.name if cmd else None, latency_ms=round((now_ns - utt.t_ns) / 1e6, 1))
            if cmd is None:
                self.say("sorry, say that again", PRIORITY_INFO, now_ns, key="sorry")
            else:
                out.append(cmd)
        return out

    # -------------------------------------------------------------- out
    def say(self, text: str, priority: int, now_ns: int, key: str | None = None) -> None:
        """Queue a message. A message with the same key said within the repeat interval is dropped."""
        key = key or text
        last = self._last_said_ns.get(key)
        if last is not None and (now_ns - last) < self.config.repeat_interval_s * 1e9:
            return
        self._last_said_ns[key] = now_ns
        # drop an older queued message with the same key: the newer one supersedes it
        self._queue = [m for m in self._queue if m.key != key]
        heapq.heapify(self._queue)
        self._counter += 1
        heapq.heappush(self._queue, _Message((-priority, self._counter), text, priority, key))

    def vibrate(self, name: str, now_ns: int) -> None:
        self._pattern = PATTERNS[name]
        self._pattern_start_ns = now_ns
        self.emit("haptic", pattern=name)

    def step(self, now_ns: int, background_level: float = 0.0) -> None:
        """Advance speech and the haptic pattern by one tick."""
        self._step_speech(now_ns)
        self._step_haptic(now_ns, background_level)

    def _step_speech(self, now_ns: int) -> None:
        if not self._queue:
            return
        out = self.hal.speech_out
        try:
            speaking = out.is_speaking()
            top = self._queue[0]
            if speaking and top.priority < PRIORITY_SAFETY:
                return
            msg = heapq.heappop(self._queue)
            if speaking:
                out.cancel()
            out.say(msg.text, msg.priority)
        except DeviceError as exc:
            log.error("speech out failed: %s", exc)
            self.emit("device-error", role="speech_out", error=str(exc))
            return
        self.last_message = msg.text
        self.emit("say", text=msg.text, priority=msg.priority)

    def _step_haptic(self, now_ns: int, background_level: float) -> None:
        level = background_level
        if self._pattern is not None:
            t = now_ns - self._pattern_start_ns
            for step_level, duration in self._pattern.steps:
                if t < duration:
                    level = step_level
                    break
                t -= duration
            else:
                self._pattern = None
        if level != self._level:
            try:
                self.hal.haptic.set_intensity(level)
            except DeviceError as exc:
                log.error("haptic failed: %s", exc)
                return
            self._level = level
