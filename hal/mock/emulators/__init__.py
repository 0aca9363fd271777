"""Emulations of the real chips and protocols the Linux backends talk to.

They model the device, not the backend's expectations: register maps with reset values and
side effects (i2c), the Dynamixel protocol 2.0 wire format on a pseudo-terminal (dynamixel),
a MAVLink autopilot on loopback UDP (autopilot), an NMEA 0183 receiver on a pty (nmea), a
V4L2 capture device behind the cv2.VideoCapture API (v4l2) and the Linux sysfs PWM tree
(sysfs_pwm). The backends run unchanged on them: tests replace only the lowest layer
(smbus2.SMBus, the serial device path, the UDP address, the capture object, the sysfs root).
"""
