"""Egomotion: wheel odometry, the gyro/odometry complementary filter (seed 001 section 5.2),
and the pose at any recent instant (so flow between two frames gets the motion between
their capture times)."""
from __future__ import annotations

import math

import numpy as np

from hal.interfaces import EncoderSample, GyroSample
from hal.settings import DriveSettings


def wrap_angle(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def mean_rate(g0: GyroSample, g1: GyroSample, t0_ns: int, t1_ns: int) -> float:
    """The mean yaw rate over [t0, t1] from two gyro samples, linear between them and held
    beyond. A gyro is read once a tick: its newest rate alone, held over the whole step, leads
    the heading by half a step of every change of turn rate (doorway, turning into the
    junction: 0.1-0.2 degrees over a 0.1 s flow span, 1 px at the image's edge)."""
    a, b = g0.t_ns, g1.t_ns
    w0, w1 = g0.yaw_rate_rps, g1.yaw_rate_rps
    if t1_ns <= t0_ns:
        return w1

    def at(t: float) -> float:
        if b <= a or t >= b:
            return w1
        if t <= a:
            return w0
        return w0 + (w1 - w0) * (t - a) / (b - a)
    # the rate is piecewise linear with knots at a and b: the trapezoid rule between knots is exact
    knots = [t0_ns] + [k for k in (a, b) if t0_ns < k < t1_ns] + [t1_ns]
    area = sum(0.5 * (at(p) + at(q)) * (q - p) for p, q in zip(knots, knots[1:]))
    return area / (t1_ns - t0_ns)


class ComplementaryFilter:
    """Heading from the gyro's fine rate corrected towards odometry's drift-free heading:
    d(psi)/dt = gyro + kp*e + ki*integral(e), e = psi_odo - psi (seed 001 fig. 3). The
    integral term learns the gyro bias."""

    def __init__(self, kp_per_s: float, ki_per_s2: float):
        self.kp = kp_per_s
        self.ki = ki_per_s2
        self.heading_rad = 0.0
        self.integral = 0.0          # rad/s: the learned gyro-bias correction

    def reset(self, heading_rad: float) -> None:
        self.heading_rad = heading_rad
        self.integral = 0.0

    def update(self, gyro_rate_rps: float, odo_heading_rad: float, dt_s: float) -> float:
        e = wrap_angle(odo_heading_rad - self.heading_rad)
        self.integral += self.ki * e * dt_s
        rate = gyro_rate_rps + self.kp * e + self.integral
        self.heading_rad += rate * dt_s
        return rate


class Egomotion:
    """Fused planar pose (x, y, heading) in the odometry frame, with a ring of timestamped
    poses for interpolation at frame times."""

    RING = 256

    def __init__(self, drive: DriveSettings, kp_per_s: float, ki_per_s2: float):
        self.drive = drive
        self.cf = ComplementaryFilter(kp_per_s, ki_per_s2)
        self.x_m = 0.0
        self.y_m = 0.0
        self.odo_heading_rad = 0.0
        self.speed_mps = 0.0
        self.yaw_rate_rps = 0.0
        self._last_enc: EncoderSample | None = None
        self._gyro: tuple[GyroSample, GyroSample] | None = None    # the two newest distinct samples
        self._ring_t = np.zeros(self.RING, np.int64)
        self._ring_pose = np.zeros((self.RING, 3))
        self._n = 0
        self._poses: dict[int, tuple[float, float, float]] = {}   # pose_at's answers since the last sample

    @property
    def heading_rad(self) -> float:
        return self.cf.heading_rad

    def _push(self, t_ns: int) -> None:
        i = self._n % self.RING
        self._ring_t[i] = t_ns
        self._ring_pose[i] = (self.x_m, self.y_m, self.cf.heading_rad)
        self._n += 1
        self._poses.clear()

    def update(self, enc: EncoderSample | None, gyro: GyroSample | None) -> None:
        """Feed the tick's newest samples; a repeated encoder sample (same seq) is ignored."""
        if enc is None:
            return
        last = self._last_enc
        if last is not None and enc.seq == last.seq:
            return
        self._last_enc = enc
        if last is None:
            self._gyro = None if gyro is None else (gyro, gyro)
            self._push(enc.t_ns)
            return
        dt = (enc.t_ns - last.t_ns) / 1e9
        if dt <= 0:
            return
        r, b = self.drive.wheel_radius_m, self.drive.track_width_m
        dl = (enc.left_rad - last.left_rad) * r
        dr = (enc.right_rad - last.right_rad) * r
        ds = 0.5 * (dl + dr)
        dpsi_odo = (dr - dl) / b
        odo_heading0 = self.odo_heading_rad      # the filter compares the two headings at the step's start
        self.odo_heading_rad += dpsi_odo
        if gyro is not None:
            g = self._gyro
            if g is None or gyro.t_ns - g[1].t_ns > 2 * (enc.t_ns - last.t_ns):
                g = (gyro, gyro)        # no sample just before this one (start, a gap): held
            elif gyro.seq != g[1].seq:
                g = (g[1], gyro)
            self._gyro = g
            gyro_rate = mean_rate(g[0], g[1], last.t_ns, enc.t_ns)
        else:
            gyro_rate = dpsi_odo / dt
        psi0 = self.cf.heading_rad
        rate = self.cf.update(gyro_rate, odo_heading0, dt)
        # the turn rate now, for extrapolation: the newest sample, not the interval's mean
        self.yaw_rate_rps = rate + (gyro.yaw_rate_rps - gyro_rate if gyro is not None else 0.0)
        mid = psi0 + 0.5 * (self.cf.heading_rad - psi0)   # midpoint rule for the arc
        self.x_m += ds * math.cos(mid)
        self.y_m += ds * math.sin(mid)
        self.speed_mps = ds / dt
        self._push(enc.t_ns)

    def pose_at(self, t_ns: int) -> tuple[float, float, float]:
        """Pose at t_ns: interpolated within the ring, extrapolated (constant v, omega) past
        its newest sample, the oldest kept pose before it. Several stages ask for the same
        instants (a frame's, its base frame's) between two samples: each is computed once."""
        pose = self._poses.get(t_ns)
        if pose is None:
            pose = self._poses[t_ns] = self._pose_at(t_ns)
        return pose

    def _pose_at(self, t_ns: int) -> tuple[float, float, float]:
        n = min(self._n, self.RING)
        if n == 0:
            return (0.0, 0.0, 0.0)
        newest = (self._n - 1) % self.RING
        t_new = int(self._ring_t[newest])
        if t_ns >= t_new:
            dt = (t_ns - t_new) / 1e9
            x, y, psi = self._ring_pose[newest]
            return (x + self.speed_mps * dt * math.cos(psi), y + self.speed_mps * dt * math.sin(psi),
                    psi + self.yaw_rate_rps * dt)
        idx = np.arange(newest - n + 1, newest + 1) % self.RING    # oldest .. newest (one call, not a list of n)
        ts = self._ring_t[idx]
        if t_ns <= ts[0]:
            return tuple(self._ring_pose[idx[0]])
        j = int(np.searchsorted(ts, t_ns))
        a, b = idx[j - 1], idx[j]
        f = (t_ns - ts[j - 1]) / max(1, ts[j] - ts[j - 1])
        return tuple(self._ring_pose[a] + f * (self._ring_pose[b] - self._ring_pose[a]))

    def motion_between(self, t0_ns: int, t1_ns: int) -> tuple[float, float, float]:
        """(dx, dy, dyaw) of the robot from t0 to t1, dx, dy in the robot frame at t0."""
        x0, y0, p0 = self.pose_at(t0_ns)
        x1, y1, p1 = self.pose_at(t1_ns)
        c, s = math.cos(p0), math.sin(p0)
        ddx, ddy = x1 - x0, y1 - y0
        return (c * ddx + s * ddy, -s * ddx + c * ddy, p1 - p0)
