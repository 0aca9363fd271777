"""Real backends for Linux boards (Raspberry Pi class). Vendor libraries (cv2, dynamixel_sdk,
pymavlink, smbus2, serial, pynmeagps) are imported inside the backend modules' functions, so
`import hal.linux` and the registry work on any PC. Audio and speech live in hal.linux.speech.
"""
DRIVERS = {
    ("camera", "v4l2"): ("hal.linux.camera:V4L2Camera", "hal.linux.camera:V4L2CameraSettings"),
    ("drive", "dynamixel"): ("hal.linux.dynamixel:DynamixelDrive", "hal.linux.dynamixel:DynamixelDriveSettings"),
    ("drive", "mavlink"): ("hal.linux.mavlink:MavlinkDrive", "hal.linux.mavlink:MavlinkDriveSettings"),
    ("gyro", "mavlink"): ("hal.linux.mavlink:MavlinkGyro", "hal.linux.mavlink:MavlinkGyroSettings"),
    ("gps", "mavlink"): ("hal.linux.mavlink:MavlinkGps", "hal.linux.mavlink:MavlinkGpsSettings"),
    ("battery", "mavlink"): ("hal.linux.mavlink:MavlinkBattery", "hal.linux.mavlink:MavlinkBatterySettings"),
    ("gyro", "mpu6050"): ("hal.linux.mpu6050:Mpu6050Gyro", "hal.linux.mpu6050:Mpu6050Settings"),
    ("haptic", "drv2605l"): ("hal.linux.drv2605l:Drv2605lHaptic", "hal.linux.drv2605l:Drv2605lSettings"),
    ("haptic", "sysfs_pwm"): ("hal.linux.pwm_haptic:PwmHaptic", "hal.linux.pwm_haptic:PwmHapticSettings"),
    ("cane", "mcp23017"): ("hal.linux.mcp23017:Mcp23017Cane", "hal.linux.mcp23017:Mcp23017CaneSettings"),
    ("battery", "ina219"): ("hal.linux.ina219:Ina219Battery", "hal.linux.ina219:Ina219Settings"),
    ("gps", "nmea"): ("hal.linux.nmea_gps:NmeaGps", "hal.linux.nmea_gps:NmeaGpsSettings"),
}
