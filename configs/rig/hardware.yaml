# The real rig: ports and device settings. Geometry comes from common.yaml.
defaults:
  - common
  - _self_

name: bench
kind: hardware
hardware:
  motor_port: /dev/ttyUSB0
  motor_baudrate: 57600        # XL430 factory default
  board_port: /dev/ttyACM0
  board_baudrate: 115200
  stage_port: /dev/ttyUSB1
  kinect_device_id: 0
  stall_timeout_s: 0.5         # no sensor sample for this long stops the motors
