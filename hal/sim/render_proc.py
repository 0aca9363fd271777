"""A camera's renderer in a child process, for `robotapp sim --realtime`.

In a realtime run the robot's loop is paced to the wall clock. Rendered in the loop's own
process, every frame (tens of ms of NumPy and OpenCV) would have to fit in the same period as
the robot's tick and would hold the same interpreter; a real camera captures on its own
hardware. Here a child process renders: the parent sends (frame key, robot pose, people) over
a pipe, the child writes the image and its truth (depth, object id) into a shared-memory slot
and answers with the key. The camera then delivers the newest finished frame, so a render
that is not finished by the tick that wants it shows as camera latency, as it would on a
robot, never as a long tick.

A child that dies, fails to start or fails a render is a DeviceError of the camera's role:
the robot's supervisor stops and says why, as for a real camera fault.
"""
from __future__ import annotations

import logging
import multiprocessing as mp
import signal
import time
from multiprocessing import shared_memory

import numpy as np

from hal.errors import DeviceError

log = logging.getLogger("hal.sim.render_proc")

START_TIMEOUT_S = 60.0      # a spawned interpreter imports NumPy and OpenCV and unpickles the atlas
CLOSE_WAIT_S = 2.0
SLOTS = 4                   # frames in flight or finished but not yet taken


def _layout(height: int, width: int, stereo: bool) -> tuple[list[tuple[str, tuple, np.dtype, int]], int]:
    """The arrays of one slot: (name, shape, dtype, byte offset in the slot) and the slot size."""
    fields = [("gray", np.uint8), ("depth", np.float32), ("obj", np.int32)] + ([("right", np.uint8)] if stereo else [])
    out, off = [], 0
    for name, dt in fields:
        dt = np.dtype(dt)
        out.append((name, (height, width), dt, off))
        off += height * width * dt.itemsize
        off = (off + 63) // 64 * 64
    return out, off


def _views(buf, layout, slot_bytes: int, slot: int) -> dict[str, np.ndarray]:
    return {name: np.ndarray(shape, dt, buffer=buf, offset=slot * slot_bytes + off) for name, shape, dt, off in layout}


def _warm_up(renderers) -> None:
    """One render before the loop starts (OpenCV's code loaded, the atlas paged in: the first
    render of a fresh process takes many times a normal one), with the noise generator put
    back, so the child's frames are the ones the parent's renderer would have made."""
    for r in renderers:
        state = r.noise_rng.bit_generator.state
        g = r.geom
        x0, y0, x1, y1 = g.bounds
        r.render(((x0 + x1) / 2, (y0 + y1) / 2, 0.0))
        r.noise_rng.bit_generator.state = state


def _child_main(conn, renderers, shm_name: str, layout, slot_bytes: int, slots: int) -> None:
    # Ctrl-C reaches the whole process group: the parent stops the run and then this child
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    shm = shared_memory.SharedMemory(name=shm_name)
    views = [_views(shm.buf, layout, slot_bytes, s) for s in range(slots)]
    try:
        _warm_up(renderers)
        conn.send(("ready",))
        while True:
            try:
                msg = conn.recv()
                # newest wins: requests that queued up behind a slow render are skipped
                while msg[0] == "render" and conn.poll(0):
                    later = conn.recv()
                    if later[0] == "render":
                        conn.send(("skipped", msg[1], msg[2]))
                    msg = later
            except EOFError:            # the parent is gone
                return
            if msg[0] == "quit":
                return
            _, slot, key, pose, people = msg
            try:
                gray, depth, obj = renderers[0].render(pose, people)
                v = views[slot]
                v["gray"][...] = gray
                v["depth"][...] = depth
                v["obj"][...] = obj
                if len(renderers) > 1:
                    v["right"][...] = renderers[1].render(pose, people)[0]
                conn.send(("done", slot, key))
            except Exception as exc:    # reported to the parent, which raises it as a camera fault
                conn.send(("error", slot, key, f"{type(exc).__name__}: {exc}"))
    finally:
        del views                       # the buffer cannot close while arrays view it
        shm.close()


class RenderProcess:
    """One camera's renderer(s) (left, and the right eye of a stereo pair) in a child process.
    Not thread-safe: the sim's loop thread is its only user."""

    def __init__(self, renderer, right=None, *, role: str = "camera", slots: int = SLOTS,
                 start_timeout_s: float = START_TIMEOUT_S):
        self.role = role
        cam = renderer.cam
        self._layout, self._slot_bytes = _layout(cam.height, cam.width, right is not None)
        self._shm = shared_memory.SharedMemory(create=True, size=slots * self._slot_bytes)
        self._views = [_views(self._shm.buf, self._layout, self._slot_bytes, s) for s in range(slots)]
        self._free = list(range(slots))
        self._busy: dict[int, int] = {}       # key -> slot, being rendered
        self._done: dict[int, int] = {}       # key -> slot, finished, not yet taken
        self._proc = None
        self._conn = None
        # spawn, not fork: a forked copy of a process with OpenCV's worker threads can hang
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe()
        renderers = [renderer] + ([right] if right is not None else [])
        self._proc = ctx.Process(target=_child_main, name=f"sim-render-{role}", daemon=True,
                                 args=(child, renderers, self._shm.name, self._layout, self._slot_bytes, slots))
        try:
            self._proc.start()
        except Exception as exc:
            self.close()
            raise DeviceError(role, f"the sim's render process did not start: {exc}") from exc
        child.close()
        self._conn = parent
        if not parent.poll(start_timeout_s):
            self.close()
            raise DeviceError(role, f"the sim's render process did not start within {start_timeout_s:g} s")
        try:
            msg = parent.recv()
        except (EOFError, OSError):
            msg = None
        if msg != ("ready",):
            self.close()
            raise DeviceError(role, f"the sim's render process did not start (it answered {msg!r})")

    # ------------------------------------------------------------ requests
    def requested(self, key: int) -> bool:
        return key in self._busy or key in self._done

    def submit(self, key: int, pose, people) -> bool:
        """Ask for a frame. False when every slot is busy rendering (the child is behind: this
        frame is dropped, as a camera that cannot keep up drops frames)."""
        if self.requested(key):
            return True
        self.collect()
        if not self._free and len(self._done) > 1:
            # finished frames nobody took (the loop did not read the camera): all but the newest go
            self.drop(max(self._done) - 1)
        if not self._free:
            return False
        slot = self._free.pop()
        try:
            self._conn.send(("render", slot, key, tuple(float(v) for v in pose), people))
        except (OSError, ValueError) as exc:
            self._free.append(slot)
            raise self._dead(f"the sim's render process is gone ({exc})") from None
        self._busy[key] = slot
        return True

    def collect(self) -> None:
        """Take in every answer that has arrived (never waits)."""
        try:
            while self._conn.poll(0):
                msg = self._conn.recv()
                kind, slot, key = msg[0], msg[1], msg[2]
                self._busy.pop(key, None)
                if kind == "done":
                    self._done[key] = slot
                elif kind == "skipped":          # a newer request came before it was started
                    self._free.append(slot)
                else:
                    self._free.append(slot)
                    raise DeviceError(self.role, f"the sim's renderer failed on frame {key}: {msg[3]}")
        except (EOFError, OSError):
            raise self._dead("the sim's render process died") from None
        if self._busy and (self._proc is None or not self._proc.is_alive()):
            raise self._dead(f"the sim's render process died (exit code {self._proc.exitcode})")

    def wait(self, key: int, timeout_s: float) -> bool:
        """Wait up to timeout_s for frame `key` (False if it did not come)."""
        deadline = time.monotonic() + timeout_s
        while key in self._busy:
            left = deadline - time.monotonic()
            if left <= 0 or not self._conn.poll(left):
                self.collect()
                break
            self.collect()
        return key in self._done

    def newest_done(self, upto_key: int) -> int | None:
        """The newest finished frame with key <= upto_key."""
        self.collect()
        keys = [k for k in self._done if k <= upto_key]
        return max(keys) if keys else None

    def drop(self, upto_key: int) -> None:
        """Free the finished frames with key <= upto_key (older than what was delivered)."""
        for k in [k for k in self._done if k <= upto_key]:
            self._free.append(self._done.pop(k))

    def take(self, key: int) -> dict[str, np.ndarray]:
        """Copies of frame `key`'s arrays (gray, depth, obj, right); frees its slot and those of
        every older finished frame (they will never be delivered)."""
        slot = self._done.pop(key)
        out = {name: a.copy() for name, a in self._views[slot].items()}
        self._free.append(slot)
        self.drop(key - 1)
        return out

    # ------------------------------------------------------------ end
    def _dead(self, why: str) -> DeviceError:
        log.error("%s: %s", self.role, why)
        return DeviceError(self.role, why)

    def close(self) -> None:
        proc, conn = self._proc, self._conn
        self._proc = self._conn = None
        if conn is not None:
            try:
                conn.send(("quit",))
            except (OSError, ValueError):
                pass
        if proc is not None and proc.pid is not None:
            proc.join(CLOSE_WAIT_S)
            if proc.is_alive():
                proc.kill()
                proc.join(CLOSE_WAIT_S)
        if conn is not None:
            conn.close()
        if self._shm is not None:
            self._views = []
            try:
                self._shm.close()
                self._shm.unlink()
            except (BufferError, FileNotFoundError) as exc:
                log.warning("%s: render shared memory: %s", self.role, exc)
            self._shm = None
