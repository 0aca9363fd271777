"""The robot's ground speed (seed 003): GroundSpeedEstimator on the ground camera's frames (or
the forward camera's floor), in the loop or, with `[perception] ground_speed_worker`, in a
child process (worker.py) whose estimate of a frame arrives on the next tick."""
from __future__ import annotations

from hal.interfaces import Frame
from robotapp.perception.ground_speed import GroundSpeed, GroundSpeedEstimator
from robotapp.perception.worker import RestartingWorker, WorkerError

ROLE = "ground_speed"               # the role its worker's errors carry


class GroundSpeedStage:
    def __init__(self, camera_settings, role: str, worker: bool = False, timeout_s: float = 1.0):
        self.estimator: GroundSpeedEstimator | None = None
        self.worker: RestartingWorker | None = None
        if worker:
            self.worker = RestartingWorker(ROLE, GroundSpeedEstimator, (camera_settings, role), timeout_s)
        else:
            self.estimator = GroundSpeedEstimator(camera_settings, role=role)

    @property
    def error(self) -> WorkerError | None:
        """The worker's failure, until a new worker runs (None inline)."""
        return None if self.worker is None else self.worker.error

    def update(self, now_ns: int, frame: Frame | None, encoder_speed_mps: float | None,
               yaw_rate_rps: float | None) -> GroundSpeed | None:
        """This tick's new estimate, if any. frame: a new frame, or None (none this tick).
        Inline it is the frame's own; with the worker, the previous frame's."""
        if self.estimator is not None:
            return None if frame is None else self.estimator.update(frame, encoder_speed_mps, yaw_rate_rps)
        w = self.worker
        if not w.poll(now_ns):
            return None
        estimate = None
        if w.pending:
            ok, estimate = w.take()
            if not ok:
                return None
        if frame is not None:
            w.submit(frame, encoder_speed_mps, yaw_rate_rps)
        return estimate

    def close(self) -> None:
        if self.worker is not None:
            self.worker.close()
