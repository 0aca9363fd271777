"""Boxed in: neither the walk nor a turn on the spot either way is clear (the robot stands in
a corner, or along a wall with something ahead: a turn on the spot swings its square body's
corners into the wall). Standing there for ever leaves a blind user stranded, so after
`back_wait_s` it announces that it backs up, waits `back_lead_s` for the user to step back,
and backs up slowly until a turn on the spot is clear again, and `back_spare_m` more, at
most `back_max_m`, and never into a remembered obstacle or while the user pushes the handle
in (the lower limit switch: they are not stepping back). Then it asks the user for help:
"please pull me back a step". A pull is the handle held out at the end of its travel (the
upper limit switch) while it asks; the robot then follows it back slowly, at most
`back_max_m`, as long as the pull lasts, and then looks anew from there. The user stands
behind, where the camera never looks, so their pull says more of the way back than what the
robot remembers there from passing views; only what stays put (a wall seen for a while, or
touched: the caller's `pull_clear`) stops it.

After a contact (a bump, a wheel stall) the robot backs off `back_max_m` on the user's go
before it turns (`request`): what it touched is there but only the touched points are
known, and a wall goes on beyond them, so the room a turn seems to have there is not to be
trusted (soak-hall, 420 s: it backed 5 cm, turned, and stalled its corner on the wall)."""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class BackStep:
    v_mps: float          # 0 (stand) or -back_speed_mps
    say: str | None       # what to tell the user this tick, if anything
    buzz: str | None      # ... and the haptic pattern with it
    reason: str
    pulled: bool = False  # following the user's pull (checked against what stays put only)


class BackingUp:
    def __init__(self, gc):
        self.gc = gc
        self.reset()

    def reset(self) -> None:
        self._requested = False                            # a back-off after a contact
        self._boxed_since_ns: int | None = None
        self._announced_ns: int | None = None
        self._start_xy: tuple[float, float] | None = None
        self._asked_ns: int | None = None
        self._clear_xy: tuple[float, float] | None = None   # where a quarter turn first had room
        self._pull_xy: tuple[float, float] | None = None    # where the user's pull began

    def request(self) -> None:
        """Back off now (after the announcement and its lead), the whole back_max_m."""
        self.reset()
        self._requested = True

    @property
    def requested(self) -> bool:
        return self._requested

    @property
    def backing(self) -> bool:
        """Under way: it goes on until a turn on the spot has room (see step)."""
        return self._start_xy is not None and self._asked_ns is None

    def step(self, now_ns: int, boxed: bool, xy: tuple[float, float], back_clear: bool,
             handle_pushed: bool, turn_clear: bool = False, handle_pulled: bool = False,
             pull_clear: bool = False) -> BackStep | None:
        """None: not boxed in (or not for long), guidance's own command stands. Once it backs,
        it backs until `turn_clear` (the caller's check that a turn on the spot has room for a
        quarter turn, not just the first degrees: else it would nibble back a few millimetres
        at a time, with a new announcement each time)."""
        gc = self.gc
        if self.backing:
            backed = math.dist(xy, self._start_xy)
            if self._requested:
                if backed < gc.back_max_m and back_clear and not handle_pushed:
                    return BackStep(-gc.back_speed_mps, None, None, "backing off")
                self.reset()            # backed off (or cannot): guidance goes on from here
                return None
            if turn_clear and self._clear_xy is None:
                self._clear_xy = xy
            # then back_spare_m more (what it remembers, a contact above all, is known to a few
            # cm), or less where back_max_m ends it: the turn has room
            if self._clear_xy is not None and (math.dist(xy, self._clear_xy) >= gc.back_spare_m
                                               or backed >= gc.back_max_m):
                self.reset()
                return None
            if backed < gc.back_max_m and back_clear and not handle_pushed:
                return BackStep(-gc.back_speed_mps, None, None, "boxed in: backing up")
            return self._ask(now_ns)
        if not (boxed or self._requested):
            self.reset()
            return None
        if self._boxed_since_ns is None:
            self._boxed_since_ns = now_ns
        if not self._requested and (now_ns - self._boxed_since_ns) / 1e9 < gc.back_wait_s:
            return None
        soon = "backing off soon" if self._requested else "boxed in: backing up soon"
        if self._announced_ns is None:
            self._announced_ns = now_ns
            say = "backing up, step back" if self._requested else "boxed in. backing up, step back"
            return BackStep(0.0, say, "turn", soon)
        if (now_ns - self._announced_ns) / 1e9 < gc.back_lead_s:
            return BackStep(0.0, None, None, soon)
        if self._asked_ns is None:
            self._start_xy = xy
            return self.step(now_ns, boxed, xy, back_clear, handle_pushed, turn_clear)
        if handle_pulled and pull_clear and (self._pull_xy is None or math.dist(xy, self._pull_xy) < gc.back_max_m):
            first = self._pull_xy is None
            if first:
                self._pull_xy = xy
            return BackStep(-gc.back_speed_mps, "following you back" if first else None, None, "pulled back by the user",
                            pulled=True)
        if self._pull_xy is not None:
            self.reset()                # the pull is over: guidance looks anew from here
            return None
        if (now_ns - self._asked_ns) / 1e9 >= gc.back_remind_s:
            return self._ask(now_ns)
        return BackStep(0.0, None, None, "boxed in: waiting for help")

    def _ask(self, now_ns: int) -> BackStep:
        self._asked_ns = now_ns
        return BackStep(0.0, "boxed in. please pull me back a step", "stop", "boxed in: waiting for help")
