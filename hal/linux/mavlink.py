"""A Pixhawk-class autopilot running ArduPilot Rover, over MAVLink 2 (pymavlink): the drive,
the gyro, the GPS and the battery of the board share one link (one per connection string).

Drive command: SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_BODY_NED with only vx and yaw_rate
used (type_mask ignores position, vy, vz, acceleration and yaw), in GUIDED mode. Why: it
carries the loop's own quantities in SI units (m/s forward, rad/s), and Rover turns exactly
that pair into its speed and turn-rate controllers (set_desired_turn_rate_and_speed), closed
on its own IMU and wheel encoders. RC_CHANNELS_OVERRIDE and MANUAL_CONTROL are unitless
stick positions whose meaning depends on RC calibration and throttle/steering mixing, and
they bypass the autopilot's speed control. Rover stops by itself when guided targets stop
arriving (a dead companion computer does not leave the robot driving). NED z is down, so
yaw_rate = -omega (REP 103 counter-clockwise positive).

Supervision: a missing autopilot HEARTBEAT for heartbeat_timeout_s is DeviceDisconnected on
every device of the link until heartbeats come back.

Bad input: the link locks onto one autopilot, the first vehicle HEARTBEAT heard (or the
configured `autopilot_system`), and takes messages, acknowledgements and heartbeats only from
its system and component: another vehicle, a GCS or a spoofer on the same wire can neither
keep a dead link alive nor redirect the drive's targets. Every other frame is counted and
dropped (`counts`: bad CRC or framing, unknown message id, foreign source, backlog overflow),
with a warning logged at most every few seconds. Values a device turns into a sample are
checked (finite, in range): a bad one is DeviceBadData.
"""
from __future__ import annotations

import inspect
import logging
import math
import threading
import time
from dataclasses import dataclass

from hal.errors import DeviceBadData, DeviceDisconnected, DeviceTimeout
from hal.interfaces import BatterySample, EncoderSample, GpsFix, GyroSample
from hal.schema import setting
from hal.settings import BatterySettings, DriveSettings, GpsSettings, GyroSettings

log = logging.getLogger("hal.linux.mavlink")

ROVER_GUIDED = 15
# ignore x y z, vy vz, afx afy afz, yaw; use vx and yaw_rate
TYPE_MASK_VX_YAWRATE = 1 | 2 | 4 | 16 | 32 | 64 | 128 | 256 | 1024
GPS_FIX_TO_NMEA = {0: 0, 1: 0, 2: 1, 3: 1, 4: 2, 5: 5, 6: 4, 7: 1, 8: 6}   # GPS_FIX_TYPE -> GGA quality
MAX_BACKLOG_BYTES = 65_536      # unparsed receive buffer; more is a flood and is dropped
MAX_FRAMES_PER_DRAIN = 64       # frames parsed per hold of the I/O lock: a flood cannot hold up a send
REJECT_LOG_PERIOD_S = 5.0       # at most one warning per this about dropped frames
MAX_WHEEL_DISTANCE_M = 1e7      # beyond this a cumulative wheel distance is corrupt, not travelled


@dataclass(frozen=True)
class MavlinkLinkSettings:
    connection: str = setting("/dev/serial0", doc="pymavlink connection: a serial device, or udpin:HOST:PORT")
    baud_rate: int = setting(921600, ge=9600, doc="TELEM2 baud (SERIAL2_BAUD=921)")
    source_system: int = setting(1, ge=1, le=255, doc="must match the autopilot's SYSID_MYGCS for failsafes")
    source_component: int = setting(191, ge=1, le=255, doc="191 = MAV_COMP_ID_ONBOARD_COMPUTER")
    heartbeat_timeout_s: float = setting(2.0, gt=0, doc="autopilot heartbeat silence that is a fault")
    stream_rate_hz: float = setting(50.0, gt=0, le=400, doc="requested rate of IMU, attitude, wheel distance")
    imu_message: str = setting("SCALED_IMU", doc="SCALED_IMU or RAW_IMU for the gyro")
    raw_imu_gyro_lsb_rps: float = setting(0.001, gt=0, doc="RAW_IMU gyro units (ArduPilot sends mrad/s)")
    autopilot_system: int = setting(0, ge=0, le=255, doc="the autopilot's SYSID_THISMAV; 0: the first autopilot heard")

    def __post_init__(self):
        if self.imu_message not in ("SCALED_IMU", "RAW_IMU"):
            raise ValueError(f"imu_message: SCALED_IMU or RAW_IMU, got {self.imu_message!r}")


@dataclass(frozen=True)
class MavlinkDriveSettings(DriveSettings, MavlinkLinkSettings):
    arm: bool = setting(True, doc="set GUIDED and arm at start, disarm at close")
    command_timeout_s: float = setting(0.5, gt=0, doc="no command for this long: send zero speed")
    ack_timeout_s: float = setting(3.0, gt=0)


@dataclass(frozen=True)
class MavlinkGyroSettings(GyroSettings, MavlinkLinkSettings):
    pass


@dataclass(frozen=True)
class MavlinkGpsSettings(GpsSettings, MavlinkLinkSettings):
    pass


@dataclass(frozen=True)
class MavlinkBatterySettings(BatterySettings, MavlinkLinkSettings):
    full_v: float = setting(12.6, gt=0, doc="used when the autopilot sends no battery_remaining")
    empty_v: float = setting(10.5, gt=0)


def mavutil_v2():
    """pymavlink's mavutil on MAVLink 2 with the ardupilotmega dialect (WHEEL_DISTANCE is
    message 9000, beyond MAVLink 1). pymavlink reads MAVLINK20 when it loads a dialect."""
    import os
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil
    if mavutil.mavlink is None or not mavutil.mavlink.__name__.endswith("v20.ardupilotmega"):
        mavutil.set_dialect("ardupilotmega")
    return mavutil


class MavlinkLink:
    """One MAVLink connection, a reader thread, the newest of each message kept."""

    def __init__(self, settings: MavlinkLinkSettings, clock, role: str = "drive"):
        mavutil = mavutil_v2()
        self.role = role
        self._mavutil = mavutil
        self.settings = settings
        self.clock = clock
        self.refs = 0
        self._lock = threading.Lock()
        # pymavlink's connection is not thread-safe (its UDP client set changes under a send,
        # its send sequence number): every receive and send holds this
        self._io = threading.Lock()
        self.latest: dict[str, tuple[int, int, object]] = {}   # type -> (t_ns, seq, msg), the autopilot's
        self.acks: dict[int, int] = {}                          # command -> result, for commands sent
        self._pending: set[int] = set()                         # commands waiting for an ack
        self.heartbeat_ns: int | None = None
        self.heartbeat = None
        self.target = (1, 1)
        self.locked: tuple[int, int] | None = None              # (system, component) of the autopilot
        self.counts = {"accepted": 0, "bad": 0, "unknown": 0, "foreign": 0, "overflow": 0}
        self._next_reject_log = 0.0
        self._stop = threading.Event()
        extra = {}
        if "udp_timeout" in inspect.signature(mavutil.mavlink_connection).parameters:
            # udpin answers every address it heard from: forget senders silent this long
            extra["udp_timeout"] = max(5.0, 2 * settings.heartbeat_timeout_s)
        try:
            self.mav = mavutil.mavlink_connection(settings.connection, baud=settings.baud_rate,
                                                  source_system=settings.source_system,
                                                  source_component=settings.source_component,
                                                  autoreconnect=True, dialect="ardupilotmega", **extra)
        except Exception as exc:   # serial.SerialException, OSError, socket errors
            raise DeviceDisconnected(role, f"cannot open MAVLink {settings.connection}: {exc}") from exc
        self._thread = threading.Thread(target=self._run, name="mavlink-rx", daemon=True)
        self._thread.start()
        self._hb_thread = threading.Thread(target=self._send_heartbeats, name="mavlink-hb", daemon=True)
        self._hb_thread.start()

    @property
    def bad_packets(self) -> int:
        return self.counts["bad"]

    def _run(self) -> None:
        more = False                          # the last drain stopped at its cap
        while not self._stop.is_set():
            msgs = []
            try:
                if not more:
                    self.mav.select(0.05)    # wait outside the lock; then drain what is there
                with self._io:
                    while len(msgs) < MAX_FRAMES_PER_DRAIN:
                        msg = self.mav.recv_match(blocking=False)
                        if msg is None:
                            break
                        msgs.append(msg)
                    self._bound_backlog()
            except Exception as exc:  # a garbled frame pymavlink did not absorb, or a closed port
                if self._stop.is_set():
                    return
                self._reject("bad", f"receive: {exc}")
                time.sleep(0.01)
            more = len(msgs) >= MAX_FRAMES_PER_DRAIN
            for msg in msgs:
                try:
                    self._take(msg)
                except Exception as exc:   # a frame pymavlink decoded into something odd: drop it, live on
                    self._reject("bad", f"{type(exc).__name__}: {exc}")

    def send(self, name: str, *args) -> None:
        """pymavlink's `<name>_send(*args)`, under the I/O lock. OSError when the port is gone."""
        with self._io:
            getattr(self.mav.mav, name + "_send")(*args)

    def _take(self, msg) -> None:
        """Keep one received message if it is the autopilot's and known; count it otherwise."""
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "BAD_DATA":
            self._reject("bad", getattr(msg, "reason", "bad data"))
            return
        if kind.startswith("UNKNOWN_"):
            self._forget(msg, src, kind)
            self._reject("unknown", kind)
            return
        now = self.clock.now_ns()
        with self._lock:
            if self.locked is None and kind == "HEARTBEAT" and self._is_autopilot(msg):
                self.locked = self.target = src
                log.info("mavlink: autopilot is system %d component %d (type %d)", src[0], src[1], msg.type)
            if src != self.locked:
                foreign = True
            else:
                foreign = False
                self.counts["accepted"] += 1
                if kind == "HEARTBEAT":
                    self.heartbeat_ns, self.heartbeat = now, msg
                elif kind == "COMMAND_ACK" and msg.command in self._pending:
                    self.acks[msg.command] = msg.result
                seq = self.latest.get(kind, (0, 0, None))[1] + 1
                self.latest[kind] = (now, seq, msg)
        if foreign:
            self._forget(msg, src, kind)
            self._reject("foreign", f"{kind} from system {src[0]} component {src[1]}")

    def _is_autopilot(self, hb) -> bool:
        want = self.settings.autopilot_system
        return (want == 0 or hb.get_srcSystem() == want) and self.mav.probably_vehicle_heartbeat(hb)

    def _forget(self, msg, src: tuple[int, int], kind: str) -> None:
        """Drop what pymavlink cached for a frame we reject (it keeps the newest message of
        every type of every source, "UNKNOWN_<id>" included): noise must not grow memory."""
        mav = self.mav
        state, last_seq = getattr(mav, "sysid_state", {}), getattr(mav, "last_seq", {})
        if src != self.locked:
            last_seq.pop(src, None)
        kept = {getattr(mav, "sysid", 0), self.locked[0] if self.locked else None}   # pymavlink's own, ours
        if src[0] not in kept:
            state.pop(src[0], None)
        elif src[0] in state:
            state[src[0]].messages.pop(kind, None)
        params = getattr(mav, "param_state", {})
        if len(params) > 1:       # we never fetch parameters: a PARAM_VALUE flood would grow these
            own = getattr(mav, "param_sysid", None)
            for key in [k for k in params if k != own]:
                del params[key]

    def _bound_backlog(self) -> None:
        # over UDP pymavlink reads a datagram per message: datagrams of many frames pile up
        parser = getattr(self.mav, "mav", None)
        if parser is None or parser.buf_len() <= MAX_BACKLOG_BYTES:
            return
        parser.buf, parser.buf_index = bytearray(), 0
        parser.expected_length = 8     # pymavlink's initial HEADER_LEN_V1 + 2
        self._reject("overflow", f"receive backlog over {MAX_BACKLOG_BYTES} bytes dropped")

    def _reject(self, why: str, detail: str) -> None:
        self.counts[why] += 1
        now = time.monotonic()
        if now >= self._next_reject_log:
            self._next_reject_log = now + REJECT_LOG_PERIOD_S
            log.warning("mavlink %s: dropped frames so far %s (last: %s)", self.settings.connection,
                        {k: v for k, v in self.counts.items() if k != "accepted"}, detail)

    def _send_heartbeats(self) -> None:
        # ArduPilot's GCS failsafe watches for our heartbeat (1 Hz)
        m = self._mavutil.mavlink
        while not self._stop.wait(1.0):
            try:
                self.send("heartbeat", m.MAV_TYPE_ONBOARD_CONTROLLER, m.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            except Exception as exc:
                log.debug("heartbeat send: %s", exc)

    def wait_heartbeat(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while self.heartbeat_ns is None:
            if time.monotonic() > deadline:
                raise DeviceTimeout(self.role, f"no autopilot HEARTBEAT on {self.settings.connection} in {timeout_s:g} s")
            time.sleep(0.01)

    def check(self, role: str) -> None:
        """Raise DeviceDisconnected when the autopilot's heartbeat is older than the timeout."""
        with self._lock:
            t = self.heartbeat_ns
        if t is None or self.clock.now_ns() - t > self.settings.heartbeat_timeout_s * 1e9:
            age = "never" if t is None else f"{(self.clock.now_ns() - t) / 1e9:.1f} s ago"
            raise DeviceDisconnected(role, f"autopilot heartbeat lost (last {age})")

    def get(self, kind: str):
        with self._lock:
            return self.latest.get(kind)

    def request_streams(self) -> None:
        m = self._mavutil.mavlink
        interval_us = int(1e6 / self.settings.stream_rate_hz)
        for msg_id, us in ((m.MAVLINK_MSG_ID_SCALED_IMU, interval_us), (m.MAVLINK_MSG_ID_RAW_IMU, interval_us),
                           (m.MAVLINK_MSG_ID_ATTITUDE, interval_us), (9000, interval_us),   # WHEEL_DISTANCE
                           (m.MAVLINK_MSG_ID_GPS_RAW_INT, 200_000), (m.MAVLINK_MSG_ID_SYS_STATUS, 500_000)):
            self.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, us)

    def command(self, cmd: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        with self._lock:
            self.acks.pop(cmd, None)
        self.send("command_long", self.target[0], self.target[1], cmd, 0, *p)

    def command_acked(self, role: str, cmd: int, timeout_s: float, *params: float) -> None:
        with self._lock:
            self._pending.add(cmd)
        try:
            self.command(cmd, *params)
            deadline = time.monotonic() + timeout_s
            while True:
                with self._lock:
                    result = self.acks.pop(cmd, None)
                if result is not None:
                    if result != 0:
                        raise DeviceBadData(role, f"autopilot refused command {cmd}: MAV_RESULT {result}")
                    return
                if time.monotonic() > deadline:
                    raise DeviceTimeout(role, f"no COMMAND_ACK for command {cmd} in {timeout_s:g} s")
                time.sleep(0.005)
        except OSError as exc:
            raise DeviceDisconnected(role, f"send command {cmd}: {exc}") from exc
        finally:
            with self._lock:
                self._pending.discard(cmd)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self._hb_thread.join(timeout=1.5)
        try:
            self.mav.close()
        except Exception:
            pass  # a socket or port already gone


def _link(settings: MavlinkLinkSettings, ctx, role: str) -> MavlinkLink:
    """The board's link for this connection string, opened by the first device that asks."""
    key = f"mavlink:{settings.connection}"
    link = ctx.shared.get(key)
    if link is None:
        link = MavlinkLink(settings, ctx.clock, role)
        ctx.shared[key] = link
        try:
            link.wait_heartbeat(max(3.0, settings.heartbeat_timeout_s))
            link.request_streams()
        except BaseException:
            link.close()
            ctx.shared.pop(key, None)
            raise
    link.refs += 1
    return link


class _OnLink:
    role = "device"

    def __init__(self, settings, ctx):
        self.settings = settings
        self.clock = ctx.clock
        self._ctx = ctx
        self.link = _link(settings, ctx, self.role)
        self._closed = False

    def _fresh(self, kind: str):
        self.link.check(self.role)
        return self.link.get(kind)

    def probe(self) -> dict:
        hb = self.link.heartbeat
        return {"connection": self.settings.connection, "heartbeat": hb is not None,
                "autopilot": getattr(hb, "autopilot", None), "vehicle_type": getattr(hb, "type", None),
                "system": self.link.target[0], "armed": bool(hb and hb.base_mode & 128),
                "custom_mode": getattr(hb, "custom_mode", None),
                "messages": sorted(self.link.latest), "frames": dict(self.link.counts)}

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self.link.refs -= 1
        if self.link.refs <= 0:
            self.link.close()
            self._ctx.shared.pop(f"mavlink:{self.settings.connection}", None)


class MavlinkDrive(_OnLink):
    role = "drive"

    def __init__(self, settings: MavlinkDriveSettings, ctx):
        super().__init__(settings, ctx)
        m = self.link._mavutil.mavlink
        self._m = m
        self._lock = threading.Lock()
        self._cmd = (0.0, 0.0)
        self._last_cmd_ns = self.clock.now_ns()
        self._seq = 0
        self._last_wheel = None
        self._last_wheel_us = None
        self._last = None
        try:
            if settings.arm:
                self.link.command_acked(self.role, m.MAV_CMD_DO_SET_MODE, settings.ack_timeout_s,
                                        m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, ROVER_GUIDED)
                self.link.command_acked(self.role, m.MAV_CMD_COMPONENT_ARM_DISARM, settings.ack_timeout_s, 1)
        except BaseException:
            super().close()
            raise
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="mavlink-drive", daemon=True)
        self._thread.start()

    def _send(self, v_mps: float, omega_rps: float) -> None:
        t_boot_ms = (self.clock.now_ns() // 1_000_000) & 0xFFFFFFFF
        self.link.send(
            "set_position_target_local_ned", t_boot_ms, self.link.target[0], self.link.target[1], self._m.MAV_FRAME_BODY_NED,
            TYPE_MASK_VX_YAWRATE, 0, 0, 0, v_mps, 0, 0, 0, 0, 0, 0, -omega_rps)

    def _run(self) -> None:
        # Guided targets are refreshed at 20 Hz: Rover drops a target older than ~1 s
        while not self._stop.wait(0.05):
            with self._lock:
                v, w = self._cmd
                if self.clock.now_ns() - self._last_cmd_ns > self.settings.command_timeout_s * 1e9:
                    v = w = 0.0
            try:
                self._send(v, w)
            except Exception as exc:
                log.debug("drive send: %s", exc)

    def set_velocity(self, v_mps: float, omega_rps: float) -> None:
        self.link.check(self.role)
        v, w = float(v_mps), float(omega_rps)
        if not (math.isfinite(v) and math.isfinite(w)):
            self.stop()
            raise DeviceBadData(self.role, f"non-finite velocity command ({v}, {w}): stopped")
        with self._lock:
            self._cmd = (v, w)
            self._last_cmd_ns = self.clock.now_ns()
        try:
            self._send(v, w)
        except OSError as exc:    # serial.SerialException is one
            raise DeviceDisconnected(self.role, f"send target: {exc}") from exc

    def set_wheel_velocities(self, left_rps: float, right_rps: float) -> None:
        s = self.settings
        lim = s.max_wheel_rps
        left, right = max(-lim, min(lim, left_rps)), max(-lim, min(lim, right_rps))
        v = s.wheel_radius_m * (left + right) / 2
        w = s.wheel_radius_m * (right - left) / s.track_width_m
        self.set_velocity(v, w)

    def stop(self) -> None:
        with self._lock:
            self._cmd = (0.0, 0.0)
            self._last_cmd_ns = self.clock.now_ns()
        try:
            self._send(0.0, 0.0)
        except OSError as exc:
            raise DeviceDisconnected(self.role, f"send stop: {exc}") from exc

    def read_encoders(self) -> EncoderSample | None:
        """From WHEEL_DISTANCE (cumulative metres per wheel; Rover sends it with wheel encoders)."""
        got = self._fresh("WHEEL_DISTANCE")
        if got is None:
            return None
        t_ns, seq, msg = got
        if self._last is not None and seq == self._last_wheel:
            return self._last
        if not 2 <= msg.count <= len(msg.distance):
            raise DeviceBadData(self.role, f"WHEEL_DISTANCE has {msg.count} wheels, expected 2")
        d_left, d_right = float(msg.distance[0]), float(msg.distance[1])
        if not all(math.isfinite(d) and abs(d) <= MAX_WHEEL_DISTANCE_M for d in (d_left, d_right)):
            raise DeviceBadData(self.role, f"WHEEL_DISTANCE out of range: {d_left!r}, {d_right!r} m")
        r = self.settings.wheel_radius_m
        left, right = d_left / r, d_right / r
        # rates over the autopilot's own timestamps: receive times jitter with the link
        prev_us = self._last_wheel_us
        if self._last is not None and prev_us is not None and msg.time_usec > prev_us:
            dt = (msg.time_usec - prev_us) / 1e6
            lr, rr = (left - self._last.left_rad) / dt, (right - self._last.right_rad) / dt
        else:
            lr = rr = 0.0
        self._last_wheel_us = msg.time_usec
        self._seq += 1
        self._last_wheel = seq
        self._last = EncoderSample(t_ns, self._seq, left, right, lr, rr)
        return self._last

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        try:
            self._send(0.0, 0.0)
            if self.settings.arm:
                self.link.command(self._m.MAV_CMD_COMPONENT_ARM_DISARM, 0)
        except Exception as exc:
            log.warning("drive close: %s", exc)
        finally:
            super().close()


class MavlinkGyro(_OnLink):
    """Rates from SCALED_IMU (mrad/s) or RAW_IMU, body FRD -> robot FLU (y and z negated)."""
    role = "gyro"

    def read(self) -> GyroSample | None:
        s = self.settings
        got = self._fresh(s.imu_message)
        if got is None:
            return None
        t_ns, seq, msg = got
        lsb = 0.001 if s.imu_message == "SCALED_IMU" else s.raw_imu_gyro_lsb_rps
        rates = (msg.xgyro * lsb, -msg.ygyro * lsb, -msg.zgyro * lsb)
        accel_lsb = 9.80665e-3                        # milli-g
        accel = (msg.xacc * accel_lsb, -msg.yacc * accel_lsb, -msg.zacc * accel_lsb)
        return GyroSample(t_ns, seq, rates[2], rates, accel)

    def attitude(self) -> tuple[float, float, float] | None:
        """(roll, pitch, yaw) rad from ATTITUDE, NED: yaw clockwise from north."""
        got = self._fresh("ATTITUDE")
        if got is None:
            return None
        angles = (float(got[2].roll), float(got[2].pitch), float(got[2].yaw))
        if not all(math.isfinite(a) and abs(a) <= 2 * math.pi for a in angles):
            raise DeviceBadData(self.role, f"ATTITUDE out of range: {angles}")
        return angles


class MavlinkGps(_OnLink):
    role = "gps"

    def read(self) -> GpsFix | None:
        got = self._fresh("GPS_RAW_INT")
        if got is None:
            return None
        t_ns, seq, msg = got
        quality = GPS_FIX_TO_NMEA.get(msg.fix_type, 0)
        if quality == 0:
            return None
        if not (-90e7 <= msg.lat <= 90e7 and -180e7 <= msg.lon <= 180e7):
            raise DeviceBadData(self.role, f"GPS_RAW_INT position out of range: lat {msg.lat}, lon {msg.lon} (1e-7 deg)")
        hdop = msg.eph / 100.0 if msg.eph != 65535 else float("nan")
        return GpsFix(t_ns, seq, msg.lat / 1e7, msg.lon / 1e7, msg.alt / 1000.0, hdop, quality, msg.satellites_visible)


class MavlinkBattery(_OnLink):
    role = "battery"

    def read(self) -> BatterySample | None:
        got = self._fresh("SYS_STATUS")
        if got is None:
            return None
        t_ns, seq, msg = got
        if msg.voltage_battery in (0, 65535):
            raise DeviceBadData(self.role, "SYS_STATUS has no battery voltage (BATT_MONITOR not set?)")
        v = msg.voltage_battery / 1000.0
        current = msg.current_battery / 100.0 if msg.current_battery >= 0 else None
        s = self.settings
        if 0 <= msg.battery_remaining <= 100:
            fraction = msg.battery_remaining / 100.0
        else:
            fraction = min(1.0, max(0.0, (v - s.empty_v) / (s.full_v - s.empty_v)))
        return BatterySample(t_ns, seq, v, fraction, current)
