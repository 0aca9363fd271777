"""The interaction layer: what the user says to the robot, and what it says and vibrates back.

One speaker, one motor. Messages go through a bounded priority queue (safety over navigation
over information); never two at once: a queued message waits for the speaker unless it is
more urgent than the one playing, which it then cuts off. The same message (by key) is not
said again within repeat_interval_s. Turns and stops are announced ahead of time through
announce_turn / announce_stop (guidance calls them with the time the manoeuvre starts); an
announcement still waiting when its manoeuvre begins is dropped, since saying it during
the turn would only confuse. Haptic patterns are stepped by the loop, one level per tick,
so they stay on the loop's clock; between patterns the motor pulses for the nearest
obstacle at a rate that rises as it nears.
"""
from __future__ import annotations

import heapq
import logging
import math
from dataclasses import dataclass

from hal.errors import DeviceError
from hal.interfaces import PRIORITY_INFO, PRIORITY_NAVIGATION, PRIORITY_SAFETY, Utterance
from robotapp.interaction.commands import Command, grammar_phrases, parse_command
from robotapp.interaction.patterns import PATTERNS

log = logging.getLogger("robotapp.interaction")

SPEECH_RETRY_NS = 500_000_000     # a failed speaker is tried again after this

__all__ = ["Interaction", "Odometry", "PRIORITY_INFO", "PRIORITY_NAVIGATION", "PRIORITY_SAFETY"]

_TURN_WORDS = {"left": "turning left", "right": "turning right", "around": "turning around"}


@dataclass(order=True)
class _Message:
    sort_key: tuple
    text: str
    priority: int
    key: str
    not_after_ns: int | None = None     # drop if still waiting at this time (its event has begun)
    urgent: bool = False                # cuts a message of the same priority (a new fault)


def speech_duration_ns(text: str, rate_wpm: float) -> int:
    """How long a message takes to say: words at the set rate, plus the synthesiser's start."""
    return int(max(1, len(text.split())) * 60e9 / rate_wpm) + 200_000_000


class Odometry:
    """Distance and heading travelled since start, from the wheel encoders (differential
    drive dead reckoning). Heading is CCW positive, as REP 103."""

    def __init__(self, wheel_radius_m: float, track_width_m: float):
        self.r = wheel_radius_m
        self.track = track_width_m
        self.distance_m = 0.0
        self.heading_rad = 0.0
        self.x_m = 0.0
        self.y_m = 0.0
        self._last: tuple[float, float] | None = None
        self._seq: int | None = None

    def update(self, enc) -> None:
        if enc is None or enc.seq == self._seq:
            return
        self._seq = enc.seq
        if self._last is None:
            self._last = (enc.left_rad, enc.right_rad)
            return
        dl = (enc.left_rad - self._last[0]) * self.r
        dr = (enc.right_rad - self._last[1]) * self.r
        self._last = (enc.left_rad, enc.right_rad)
        ds = (dl + dr) / 2
        mid = self.heading_rad + (dr - dl) / (2 * self.track)
        self.x_m += ds * math.cos(mid)
        self.y_m += ds * math.sin(mid)
        self.heading_rad += (dr - dl) / self.track
        self.distance_m += abs(ds)

    def describe(self) -> str:
        deg = math.degrees(math.atan2(math.sin(self.heading_rad), math.cos(self.heading_rad)))
        straight = math.hypot(self.x_m, self.y_m)
        if abs(deg) < 10:
            turn = "facing as at the start"
        else:
            turn = f"turned {round(abs(deg))} degrees {'left' if deg > 0 else 'right'}"
        return f"walked {_metres(self.distance_m)}, {_metres(straight)} from the start, {turn}"


def _metres(m: float) -> str:
    return f"{m:.1f} metres" if m < 10 else f"{round(m)} metres"


class Interaction:
    def __init__(self, hal, config, emit, report_error=None):
        self.hal = hal
        self.config = config.interaction
        self.emit = emit                      # robot's event sink: emit(kind, **fields)
        # where a failed output goes: the robot feeds it to the supervisor on the next tick
        self.report_error = report_error or (lambda role, exc: self.emit("device-error", role=role, error=str(exc)))
        self._speech_retry_ns = 0
        self._queue: list[_Message] = []
        self._counter = 0
        self._last_said_ns: dict[str, int] = {}
        self._last_sorry_ns: int | None = None
        self._playing_priority = PRIORITY_INFO
        self.last_message = ""
        self._pattern = None
        self._pattern_start_ns = 0
        self._last_pattern_ns: dict[str, int] = {}
        self._level = 0.0
        self._proximity_m: float | None = None
        self._pulse_phase_ns = 0
        self._last_step_ns: int | None = None
        out_settings = config.settings("speech_out")
        self.rate_wpm = getattr(out_settings, "rate_wpm", 160)
        self.volume = getattr(out_settings, "volume", 0.8)
        self.pace_factor = 1.0                  # faster/slower: guidance multiplies its pace by this
        drive = config.settings("drive")
        self.odometry = Odometry(getattr(drive, "wheel_radius_m", 0.05), getattr(drive, "track_width_m", 0.30))
        self.gps = None
        # The recogniser's grammar is the command set (hal knows no commands); a mock has none.
        set_phrases = getattr(hal.speech_in, "set_phrases", None)
        if set_phrases is not None:
            set_phrases(grammar_phrases())

    # -------------------------------------------------------------- in
    def hear(self, utterances: list[Utterance], now_ns: int) -> list[Command]:
        out = []
        for utt in utterances:
            cmd = parse_command(utt.text, utt.confidence, 0.0)
            if cmd is not None:
                # stopping on a doubtful "stop" is safe; moving on a doubtful "go" is not
                need = self.config.stop_min_confidence if cmd.name in ("stop", "wait") else self.config.min_confidence
                cmd = cmd if utt.confidence >= need else None
            self.emit("heard", text=utt.text, confidence=round(utt.confidence, 3),
                      command=cmd.name if cmd else None, latency_ms=round((now_ns - utt.t_ns) / 1e6, 1))
            if cmd is None:
                self._sorry(now_ns)
            else:
                out.append(cmd)
        return out

    def _sorry(self, now_ns: int) -> None:
        last = self._last_sorry_ns
        if last is not None and now_ns - last < self.config.sorry_interval_s * 1e9:
            return
        self._last_sorry_ns = now_ns
        self.say("sorry, say that again", PRIORITY_NAVIGATION, now_ns, key="sorry")

    def sense(self, snap) -> None:
        """Keep what "where am I" needs up to date (call every tick with the snapshot)."""
        self.odometry.update(snap.encoders)
        if snap.gps is not None:
            self.gps = snap.gps

    # -------------------------------------------------------------- out
    def say(self, text: str, priority: int, now_ns: int, key: str | None = None,
            not_after_ns: int | None = None, urgent: bool = False) -> bool:
        """Queue a message; False when it was dropped because the same key was said within
        the repeat interval."""
        key = key or text
        last = self._last_said_ns.get(key)
        if last is not None and (now_ns - last) < self.config.repeat_interval_s * 1e9:
            return False
        self._last_said_ns[key] = now_ns
        # a newer message with the same key supersedes a queued older one
        self._queue = [m for m in self._queue if m.key != key]
        self._counter += 1
        self._queue.append(_Message((-priority, -int(urgent), self._counter), text, priority, key, not_after_ns,
                                    urgent))
        if len(self._queue) > self.config.queue_len:
            # bounded: drop the oldest of the least urgent messages
            low = min(m.priority for m in self._queue)
            self._queue.remove(min((m for m in self._queue if m.priority == low), key=lambda m: m.sort_key[1]))
        heapq.heapify(self._queue)
        return True

    def repeat_last(self, now_ns: int) -> None:
        text = self.last_message or "nothing to repeat"
        self.say(text, PRIORITY_NAVIGATION, now_ns, key="repeat")

    def announce_turn(self, direction: str, at_ns: int, now_ns: int) -> int:
        """Guidance will start a turn ("left", "right", "around") at at_ns: say so now and
        give the double pulse. Returns the lead in ns (negative: too late, nothing said)."""
        lead = at_ns - now_ns
        if lead <= 0:
            self.emit("announce-late", what=f"turn {direction}", lead_ms=round(lead / 1e6, 1))
            return lead
        text = _TURN_WORDS.get(direction, f"turning {direction}")
        self.say(text, PRIORITY_NAVIGATION, now_ns, key=f"turn-{direction}", not_after_ns=at_ns)
        self.vibrate("turn", now_ns, again=True)
        self.emit("announce", what=f"turn {direction}", lead_ms=round(lead / 1e6, 1))
        return lead

    def announce_stop(self, reason: str, at_ns: int, now_ns: int) -> int:
        """The robot will stop at at_ns (now_ns for an immediate stop) because of reason: say it
        (safety priority) and give the long buzz. Returns the lead in ns."""
        self.stop_reason = reason
        self.say(f"stopping, {reason}", PRIORITY_SAFETY, now_ns, key=f"stop-{reason}")
        self.vibrate("stop", now_ns, again=True)
        lead = at_ns - now_ns
        self.emit("announce", what="stop", reason=reason, lead_ms=round(lead / 1e6, 1))
        return lead

    def lead_ns(self) -> int:
        """How far ahead guidance should announce: the configured lead, and at least long
        enough for the words to be said before the manoeuvre."""
        return max(int(self.config.announce_lead_s * 1e9), speech_duration_ns("turning around", self.rate_wpm))

    stop_reason = ""

    def set_proximity(self, distance_m: float | None) -> None:
        """Nearest obstacle ahead (None: nothing near). Drives the background pulse rate."""
        self._proximity_m = distance_m

    def pulse_rate_hz(self) -> float:
        c = self.config
        d = self._proximity_m
        if d is None or d >= c.proximity_far_m:
            return 0.0
        frac = (c.proximity_far_m - max(d, c.proximity_near_m)) / (c.proximity_far_m - c.proximity_near_m)
        return c.proximity_min_hz + frac * (c.proximity_max_hz - c.proximity_min_hz)

    def change_volume(self, up: bool, now_ns: int) -> float:
        c = self.config
        new = min(1.0, max(c.min_volume, self.volume + (c.volume_step if up else -c.volume_step)))
        self.volume = round(new, 3)
        try:
            self.hal.speech_out.set_volume(self.volume)
        except DeviceError as exc:
            self.report_error("speech_out", exc)
        self.emit("volume", volume=self.volume)
        self.say(f"volume {round(self.volume * 100)} percent", PRIORITY_NAVIGATION, now_ns, key="volume")
        return self.volume

    def change_pace(self, faster: bool, now_ns: int) -> float:
        step = self.config.pace_step if faster else -self.config.pace_step
        self.pace_factor = round(min(1.5, max(0.5, self.pace_factor + step)), 3)
        self.emit("pace", factor=self.pace_factor)
        self.say(f"{'faster' if faster else 'slower'}, pace {round(self.pace_factor * 100)} percent",
                 PRIORITY_NAVIGATION, now_ns, key="pace")
        return self.pace_factor

    def where_am_i(self) -> str:
        text = self.odometry.describe()
        g = self.gps
        if g is not None and g.fix_quality > 0:
            ns = "north" if g.lat_deg >= 0 else "south"
            ew = "east" if g.lon_deg >= 0 else "west"
            text += f". GPS {abs(g.lat_deg):.4f} {ns}, {abs(g.lon_deg):.4f} {ew}"
        return text

    def vibrate(self, name: str, now_ns: int, again: bool = False) -> bool:
        """Play pattern `name`. Like a message, the same pattern is not started again within
        repeat_interval_s of its last start unless `again` (a new stop, a fault): a caller that
        asks every tick while a state lasts must not turn one long buzz into a constant one.
        Returns whether it plays."""
        last = self._last_pattern_ns.get(name)
        if not again and last is not None and now_ns - last < self.config.repeat_interval_s * 1e9:
            return False
        self._last_pattern_ns[name] = now_ns
        self._pattern = PATTERNS[name]
        self._pattern_start_ns = now_ns
        self.emit("haptic", pattern=name)
        return True

    def step(self, now_ns: int, background_level: float = 0.0) -> None:
        """Advance speech and the haptic pattern by one tick."""
        self._step_speech(now_ns)
        self._step_haptic(now_ns, background_level)

    def _step_speech(self, now_ns: int) -> None:
        # announcements whose manoeuvre has begun are stale: saying them now would mislead
        stale = [m for m in self._queue if m.not_after_ns is not None and now_ns >= m.not_after_ns]
        for m in stale:
            self.emit("announce-dropped", text=m.text)
        if stale:
            self._queue = [m for m in self._queue if m not in stale]
            heapq.heapify(self._queue)
        if not self._queue or now_ns < self._speech_retry_ns:
            return
        out = self.hal.speech_out
        msg = None
        try:
            speaking = out.is_speaking()
            top = self._queue[0]
            if speaking and (top.priority < self._playing_priority
                             or (top.priority == self._playing_priority and not top.urgent)):
                return
            msg = heapq.heappop(self._queue)
            if speaking:
                out.cancel()
                self.emit("say-cut", by=msg.text)
            out.say(msg.text, msg.priority)
        except DeviceError as exc:
            # The supervisor hears of it (a robot that cannot speak stops); a safety message is
            # kept and tried again, so the user hears it once the speaker works.
            log.error("speech out failed: %s", exc)
            self.report_error("speech_out", exc)
            self._speech_retry_ns = now_ns + SPEECH_RETRY_NS
            if msg is not None and msg.priority >= PRIORITY_SAFETY:
                heapq.heappush(self._queue, msg)
            return
        self._playing_priority = msg.priority
        if msg.key != "repeat":
            self.last_message = msg.text
        self.emit("say", text=msg.text, priority=msg.priority)

    def _step_haptic(self, now_ns: int, background_level: float) -> None:
        level = max(background_level, self._proximity_level(now_ns))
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
                self.report_error("haptic", exc)
                return
            self._level = level

    def _proximity_level(self, now_ns: int) -> float:
        # integrate the phase so a changing rate does not make the pulses jump
        rate = self.pulse_rate_hz()
        dt = 0 if self._last_step_ns is None else max(0, now_ns - self._last_step_ns)
        self._last_step_ns = now_ns
        if rate <= 0:
            self._pulse_phase_ns = 0
            return 0.0
        period = int(1e9 / rate)
        self._pulse_phase_ns = (self._pulse_phase_ns + dt) % period
        return self.config.proximity_level if self._pulse_phase_ns < self.config.proximity_pulse_ms * 1e6 else 0.0
