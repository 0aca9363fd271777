"""A perception stage in a child process: the people detector (`[perception.moving] worker`)
and ground speed (`[perception] ground_speed_worker`).

Why: these two are the tick's largest stages after the flow itself (seed 004's dense flow,
gate and blobs: ~10 ms at QVGA on a 2-core machine every other frame; seed 003's tracking of
the floor: ~5 ms every frame). In the loop's own interpreter every millisecond of them is a
millisecond of the loop's period, and the GIL keeps a thread from running them beside the
loop. In a child process each runs on another core while the loop goes on.

Timing, and why it stays deterministic: the loop submits a stage's work on the frame it is
due and takes the result on the next frame, always that one, waiting for it if it is not
there yet (at most the stage's timeout). So the result is one frame late whatever the
machine does, and on the sim's virtual clock a run gives the same result in every run of the
same scenario. The child holds the stage object and its state (the detector's history of
frames and its tracks, the estimator's key frame and filters); the pipe carries the
arguments of each call and its return value, pickled (a QVGA frame is 77 kB). A call is
sent by a thread of the worker's own: the people detector's two frames are more than a
pipe's buffer, so the write blocks until the child has read them, and on a busy machine the
child may not run for a millisecond or more; the loop's thread must not wait for that (it
was 1.2-1.8 ms a tick in soak-hall's profile, as much as the flow core).

A child that dies, hangs past the timeout or raises is a WorkerError of the stage's role:
RestartingWorker drops it and starts a new one after a doubling backoff (on the frames'
clock), and the robot treats the error as a fault of that part (robot.py, safety.py).
"""
from __future__ import annotations

import logging
import multiprocessing as mp
import queue
import signal
import threading
import weakref
from typing import Any, Callable

from hal.backoff import Backoff
from hal.errors import DeviceError

log = logging.getLogger("robotapp.perception.worker")

START_TIMEOUT_S = 60.0          # a fresh interpreter imports NumPy and OpenCV
CLOSE_WAIT_S = 2.0
RESTART_BACKOFF_S = (1.0, 8.0)  # a failed worker's successor: after 1 s, doubling to 8 s
# The fork server imports these once; each worker is then a fork of that clean, single-threaded
# process (tens of ms), not a fresh interpreter (a second or more), and never a fork of the
# robot's own process with its threads.
PRELOAD = ["numpy", "cv2", "robotapp.perception.moving", "robotapp.perception.moving_stage", "robotapp.perception.ground_speed"]


class WorkerError(DeviceError):
    """A stage's child process died, hung or failed a call. `device` is the stage's role."""


def _context():
    try:
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(PRELOAD)
        return ctx
    except ValueError:            # no fork server on this platform
        return mp.get_context("spawn")


def _child_main(conn, factory, args) -> None:
    # Ctrl-C reaches the whole process group: the parent stops the robot, then this child
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    import cv2
    cv2.setNumThreads(1)          # its own core: the loop has the other
    try:
        stage = factory(*args)
    except Exception as exc:      # noqa: BLE001 - told to the parent, which raises it
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    conn.send(("ready",))
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):     # the parent is gone
            return
        if msg[0] == "close":
            return
        if msg[0] == "reset":
            stage.reset()
            continue
        _, a, kw = msg
        try:
            out = stage.update(*a, **kw)
        except Exception as exc:      # noqa: BLE001 - a failed call is the parent's error to raise
            conn.send(("error", f"{type(exc).__name__}: {exc}"))
            continue
        conn.send(("result", out))


class _Sender:
    """The worker's messages, sent in order from a thread of their own (see the module's doc).
    A failed send is kept in `error` for the caller's next take or submit."""

    def __init__(self, conn, role: str):
        self._conn = conn
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self.error: Exception | None = None
        self._thread = threading.Thread(target=self._run, name=f"{role}-send", daemon=True)
        self._thread.start()

    def send(self, msg) -> None:
        self._queue.put(msg)

    def _run(self) -> None:
        while True:
            msg = self._queue.get()
            if msg is None:
                return
            try:
                self._conn.send(msg)
            except (OSError, ValueError) as exc:
                self.error = exc
                return

    def stop(self, timeout_s: float) -> None:
        """Send what is queued, then end the thread."""
        self._queue.put(None)
        self._thread.join(timeout_s)


def _close(proc, conn, sender: _Sender) -> None:
    sender.send(("close",))
    sender.stop(CLOSE_WAIT_S)
    proc.join(CLOSE_WAIT_S)
    if proc.is_alive():
        proc.kill()
        proc.join(CLOSE_WAIT_S)
    conn.close()


class StageWorker:
    """`factory(*args)` in a child process: `submit(...)` calls its update(...) there, `take`
    returns what that returned; calls are answered in order, one at a time."""

    def __init__(self, role: str, factory: Callable[..., Any], args: tuple):
        self.role = role
        ctx = _context()
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_child_main, args=(child, factory, args), name=role, daemon=True)
        self._proc.start()
        child.close()
        self._sender = _Sender(self._conn, role)
        # a worker nobody closed (a robot dropped without close()) still ends with it
        self._finalizer = weakref.finalize(self, _close, self._proc, self._conn, self._sender)
        self.pending = False
        msg = self._recv(START_TIMEOUT_S, "start")
        if msg[0] != "ready":
            self.close()
            raise WorkerError(role, f"did not start: {msg[1] if len(msg) > 1 else msg}")

    def _recv(self, timeout_s: float, what: str):
        try:
            if not self._conn.poll(timeout_s):
                ended = "" if self._proc.is_alive() else f" (the process ended, code {self._proc.exitcode})"
                raise WorkerError(self.role, f"no answer to {what} in {timeout_s:g} s{ended}")
            return self._conn.recv()
        except (EOFError, OSError) as exc:
            raise WorkerError(self.role, f"the process ended during {what} (code {self._proc.exitcode}): {exc}") from None

    def _send(self, msg) -> None:
        self._check_sent()
        self._sender.send(msg)

    def _check_sent(self) -> None:
        exc = self._sender.error
        if exc is not None:
            raise WorkerError(self.role, f"the process is gone (code {self._proc.exitcode}): {exc}") from None

    def submit(self, *args, **kwargs) -> None:
        if self.pending:
            raise RuntimeError("StageWorker.submit: the previous call was not taken")
        self._send(("update", args, kwargs))
        self.pending = True

    def take(self, timeout_s: float):
        """What the call submitted last returned (waiting up to timeout_s for it)."""
        if not self.pending:
            raise RuntimeError("StageWorker.take: nothing submitted")
        self.pending = False
        msg = self._recv(timeout_s, "a call")
        self._check_sent()
        if msg[0] == "error":
            raise WorkerError(self.role, f"a call failed: {msg[1]}")
        return msg[1]

    def reset(self, timeout_s: float) -> None:
        """The stage's reset() (a call still pending is answered first and dropped)."""
        if self.pending:
            self.pending = False
            self._recv(timeout_s, "a call")
        self._send(("reset",))

    @property
    def pid(self) -> int | None:
        return self._proc.pid

    def close(self) -> None:
        self._finalizer()


class RestartingWorker:
    """A StageWorker that is replaced when it fails. `error` holds the failure until a new
    worker has started (`poll` starts it once the backoff has passed on the frames' clock);
    meanwhile `worker` is None and the caller knows nothing of what the stage tracked."""

    def __init__(self, role: str, factory: Callable[..., Any], args: tuple, timeout_s: float):
        self.role, self._factory, self._args, self.timeout_s = role, factory, args, timeout_s
        self.worker: StageWorker | None = None
        self.error: WorkerError | None = None
        self._backoff = Backoff(*RESTART_BACKOFF_S)
        self._restart_ns: int | None = None
        self.restarts = 0
        self._start()

    def _start(self) -> bool:
        try:
            self.worker = StageWorker(self.role, self._factory, self._args)
        except WorkerError as exc:
            self._failed(exc)
            return False
        self.error = None
        return True

    def _failed(self, exc: WorkerError) -> None:
        log.error("%s: %s", self.role, exc)
        self.error = exc
        if self.worker is not None:
            self.worker.close()
            self.worker = None
        self._restart_ns = None         # set by the next poll, from its time

    def poll(self, t_ns: int) -> bool:
        """Is a worker running (after starting a new one if a failed one's backoff is over)?"""
        if self.worker is not None:
            return True
        if self._restart_ns is None:
            self._restart_ns = t_ns + int(self._backoff.failed() * 1e9)
        if t_ns < self._restart_ns or not self._start():
            return False
        self.restarts += 1
        self._backoff.reset()
        log.info("%s: worker restarted", self.role)
        return True

    @property
    def pending(self) -> bool:
        return self.worker is not None and self.worker.pending

    def submit(self, *args, **kwargs) -> bool:
        try:
            self.worker.submit(*args, **kwargs)
            return True
        except WorkerError as exc:
            self._failed(exc)
            return False

    def take(self) -> tuple[bool, Any]:
        """(True, what the call returned), or (False, None) when the worker failed."""
        try:
            return True, self.worker.take(self.timeout_s)
        except WorkerError as exc:
            self._failed(exc)
            return False, None

    def reset(self) -> bool:
        try:
            self.worker.reset(self.timeout_s)
            return True
        except WorkerError as exc:
            self._failed(exc)
            return False

    def close(self) -> None:
        if self.worker is not None:
            self.worker.close()
            self.worker = None
