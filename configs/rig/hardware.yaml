# The real rig: ports and device settings. Geometry comes from common.yaml.
defaults:
  - common
  - _self_

name: bench
kind: hardware
# Ports, bus settings and timeouts of the bench: settings chosen for the devices, not figures
# of the finger (assumed until set on the rig; vendor defaults where named).
hardware:
  motor_port: /dev/ttyUSB0
  motor_baudrate: 57600        # XL430 factory default
  board_port: /dev/ttyACM0
  board_baudrate: 115200
  stage_port: /dev/ttyUSB1
  kinect_device_id: 0           # the Kinect's (or camera=orbbec: the Orbbec device's) index
  # The colour camera: kinect (Azure Kinect, or an Orbbec Femto through its K4A wrapper), uvc
  # (a webcam through OpenCV's V4L2 backend), mkv (a recording replayed) or orbbec (a Femto
  # through Orbbec's own pyorbbecsdk2, untested on hardware; docs/hardware.md).
  camera: kinect
  uvc:
    device: "0"                # V4L2 index or path: /dev/video0, /dev/v4l/by-id/usb-...-video-index0
    frame_timeout_s: 2.0       # assumed: no frame for this long, the camera has stopped (60 frames)
    intrinsics_path: data/camera/uvc_intrinsics.json   # written by make camera-intrinsics
  # camera: mkv replays this k4arecorder recording as the camera, in real time.
  mkv_path: null
  stall_timeout_s: 0.5         # assumed: no sensor sample for this long stops the motors
  stage_baudrate: 115200
  stage_reply_timeout_s: 0.5   # a POS?/MOVE reply takes a few ms; longer means the stage is gone
  board_start_timeout_s: 3.0   # Uno bootloader ~1.6 s after the DTR reset, then the $H line
  # Winding of the bench (assumed until checked on the rig): raw ticks rise when the flexor is
  # taken up and fall when the extensor is released. Flip one if a motor turns the wrong way.
  flexor_take_up_sign: 1
  extensor_release_sign: -1
  motor_retries: 1             # one retry absorbs a single corrupted status packet
  motor_latency_ms: 16         # USB adapter latency (FTDI default; dynamixel-sdk's LATENCY_TIMER)
  # Robotiq 2F-85 on an RS-485/USB adapter (2F-85 defaults: 115200 8N1, Modbus device 9).
  gripper_port: /dev/ttyUSB2
  gripper_baudrate: 115200     # 2F-85 manual default
  gripper_device_id: 9         # 2F-85 manual default
  gripper_timeout_s: 0.2       # assumed: a register read takes a few ms at 115200; longer: it is gone
  gripper_activate_timeout_s: 5.0   # activation opens and closes the fingers once (~2-3 s)
  stage_driver: dynamixel      # the stage XL430 (stage.motor_id) on motor_port; serial: stage_port
  stage_advance_sign: 1        # assumed until checked on the rig: raw ticks rise as the stage presses
  # Devices from the twin instead of hardware, e.g. [camera, motors, stage] to capture from the
  # board in the AVR emulator alone (docs/hardware.md).
  twin_devices: []
# Colour controls set on the camera at start, auto exposure and auto white balance off: the
# markers' HSV thresholds (configs/markers/) hold only at the exposure and white balance they were
# tuned at (make markers-tune). All assumed until set on the bench (docs/hardware.md).
camera:
  controls:
    exposure_us: 10000         # 1/100 s: two half-periods of 50 Hz lamps, so no flicker band
    white_balance_k: 4500      # assumed: white LED bench lighting (Kinect range 2500-12500 K)
    gain: 128                  # Kinect 0-255; raise it rather than the exposure in a dim room
    powerline_hz: 50           # the room's mains frequency (60 in the Americas: exposure 8330)
