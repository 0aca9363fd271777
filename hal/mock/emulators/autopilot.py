"""A fake ArduPilot Rover on loopback UDP, speaking MAVLink 2 through pymavlink.

It sends HEARTBEAT (1 Hz, or faster for tests), SCALED_IMU, RAW_IMU, ATTITUDE,
WHEEL_DISTANCE, GPS_RAW_INT and SYS_STATUS from its own state; answers COMMAND_LONG
(DO_SET_MODE, COMPONENT_ARM_DISARM, SET_MESSAGE_INTERVAL) with COMMAND_ACK as Rover does
(arming refused without a 3D fix if `require_fix_to_arm`); and takes
SET_POSITION_TARGET_LOCAL_NED only when it is addressed to it, in GUIDED and armed, with a
velocity + yaw-rate type mask in a body frame. Accepted targets drive a differential-drive
model (speed and turn rate reached at once) whose wheel distances integrate; rejected ones
are counted in `rejected` with the reason. `silence()` stops all output (a lost link).
"""
from __future__ import annotations

import math
import socket
import threading
import time

GUIDED = 15


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class FakeAutopilot:
    def __init__(self, port: int, rate_hz: float = 50.0, heartbeat_hz: float = 5.0,
                 track_width_m: float = 0.3, system: int = 1):
        from hal.linux.mavlink import mavutil_v2
        mavutil = mavutil_v2()
        self.m = mavutil.mavlink
        self.mav = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=system, source_component=1,
                                              dialect="ardupilotmega")
        self.rate_hz = rate_hz
        self.heartbeat_hz = heartbeat_hz
        self.track_width_m = track_width_m
        self.system = system
        self.mode = 0                       # MANUAL
        self.armed = False
        self.require_fix_to_arm = False
        self.yaw_rate_rps = 0.0             # true body rate, FLU (CCW positive)
        self.fix_type = 3
        self.lat_deg, self.lon_deg, self.alt_m, self.hdop, self.satellites = 51.5, -0.12, 20.0, 0.9, 10
        self.voltage_v, self.current_a, self.remaining_pct = 12.1, 1.5, 73
        self.speed_mps, self.turn_rps = 0.0, 0.0   # the target being executed
        self.wheel_m = [0.0, 0.0]
        self.targets: list[tuple[float, float]] = []
        self.rejected: list[str] = []
        self.commands: list[int] = []
        self._silent = False
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._rx, daemon=True, name="fake-ap-rx"),
                         threading.Thread(target=self._tx, daemon=True, name="fake-ap-tx")]
        for t in self._threads:
            t.start()

    def silence(self, on: bool = True) -> None:
        self._silent = on

    def encoder(self, system: int | None = None, component: int = 1):
        """A MAVLink 2 encoder that signs frames as `system` (default: this autopilot):
        `enc.wheel_distance_encode(...).pack(enc)` is the bytes of one frame."""
        enc = self.m.MAVLink(None, srcSystem=self.system if system is None else system, srcComponent=component)
        enc.robust_parsing = True
        return enc

    def inject(self, data: bytes) -> None:
        """Raw bytes on the link from the autopilot's own socket, as line noise or a corrupted
        frame would arrive on its serial port (one datagram; empty sends nothing)."""
        if data:
            try:
                self.mav.write(data)
            except OSError:
                pass  # nobody listening yet, as on a radio

    # -------------------------------------------------------- receive
    def _rx(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.mav.recv_match(blocking=True, timeout=0.05)
            except Exception:
                continue
            if msg is None or self._silent:
                continue
            kind = msg.get_type()
            with self._lock:
                if kind == "COMMAND_LONG":
                    self._command(msg)
                elif kind == "SET_POSITION_TARGET_LOCAL_NED":
                    self._target(msg)

    def _ack(self, cmd: int, result: int) -> None:
        self.mav.mav.command_ack_send(cmd, result)

    def _command(self, msg) -> None:
        m = self.m
        self.commands.append(msg.command)
        if msg.target_system != self.system:
            return
        if msg.command == m.MAV_CMD_DO_SET_MODE:
            self.mode = int(msg.param2)
            self._ack(msg.command, m.MAV_RESULT_ACCEPTED)
        elif msg.command == m.MAV_CMD_COMPONENT_ARM_DISARM:
            if msg.param1 == 1 and self.require_fix_to_arm and self.fix_type < 3:
                self._ack(msg.command, m.MAV_RESULT_FAILED)
                return
            self.armed = msg.param1 == 1
            if not self.armed:
                self.speed_mps = self.turn_rps = 0.0
            self._ack(msg.command, m.MAV_RESULT_ACCEPTED)
        elif msg.command == m.MAV_CMD_SET_MESSAGE_INTERVAL:
            self._ack(msg.command, m.MAV_RESULT_ACCEPTED)
        else:
            self._ack(msg.command, m.MAV_RESULT_UNSUPPORTED)

    def _target(self, msg) -> None:
        m = self.m
        reason = None
        if msg.target_system != self.system:
            reason = f"target_system {msg.target_system}"
        elif msg.coordinate_frame not in (m.MAV_FRAME_BODY_NED, m.MAV_FRAME_BODY_OFFSET_NED):
            reason = f"frame {msg.coordinate_frame}"
        elif msg.type_mask & 0b1000 or msg.type_mask & 0b100000000000:
            reason = f"type_mask 0x{msg.type_mask:x} does not use vx and yaw_rate"
        elif self.mode != GUIDED:
            reason = f"mode {self.mode} is not GUIDED"
        elif not self.armed:
            reason = "disarmed"
        elif not all(math.isfinite(v) for v in (msg.vx, msg.yaw_rate)):
            reason = "non-finite target"
        if reason:
            self.rejected.append(reason)
            return
        self.speed_mps, self.turn_rps = float(msg.vx), -float(msg.yaw_rate)
        self.targets.append((self.speed_mps, self.turn_rps))
        if len(self.targets) > 10_000:
            del self.targets[:5_000]

    # -------------------------------------------------------- transmit
    def _tx(self) -> None:
        m = self.m
        t0 = time.monotonic()
        last = t0
        next_hb = t0
        while not self._stop.wait(1.0 / self.rate_hz):
            now = time.monotonic()
            dt, last = now - last, now
            with self._lock:
                if self.armed and self.mode == GUIDED:
                    half = self.turn_rps * self.track_width_m / 2
                    self.wheel_m[0] += (self.speed_mps - half) * dt
                    self.wheel_m[1] += (self.speed_mps + half) * dt
                if self._silent:
                    continue
                boot_ms = int((now - t0) * 1000)
                try:
                    if now >= next_hb:
                        next_hb = now + 1.0 / self.heartbeat_hz
                        base = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (m.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
                        self.mav.mav.heartbeat_send(m.MAV_TYPE_GROUND_ROVER, m.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                    base, self.mode, m.MAV_STATE_ACTIVE)
                        self.mav.mav.sys_status_send(0, 0, 0, 500, int(self.voltage_v * 1000),
                                                     int(self.current_a * 100), self.remaining_pct, 0, 0, 0, 0, 0, 0)
                        self.mav.mav.gps_raw_int_send(boot_ms * 1000, self.fix_type, int(self.lat_deg * 1e7),
                                                      int(self.lon_deg * 1e7), int(self.alt_m * 1000),
                                                      int(self.hdop * 100), 65535, 0, 65535, self.satellites)
                    # FRD body axes, mrad/s; z down so a CCW (FLU +) turn is negative
                    zg = int(round(-self.yaw_rate_rps * 1000))
                    self.mav.mav.scaled_imu_send(boot_ms, 0, 0, -1000, 0, 0, zg, 0, 0, 0)
                    self.mav.mav.raw_imu_send(boot_ms * 1000, 0, 0, -1000, 0, 0, zg, 0, 0, 0)
                    self.mav.mav.attitude_send(boot_ms, 0.0, 0.0, 0.0, 0.0, 0.0, -self.yaw_rate_rps)
                    dist = self.wheel_m + [0.0] * 14
                    self.mav.mav.wheel_distance_send(boot_ms * 1000, 2, dist)
                except OSError:
                    pass  # the robot side is not listening yet: UDP drops it, as on a radio

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=1.0)
        self.mav.close()
