# A two-arm magnetic rig: two Sensapex uMp manipulators carrying the magnets, two Geomagic Touch devices,
# one microscope camera. See docs/hardware.md for every field.
um_per_tick: 1.0          # position unit recorded with every episode
control_hz: 120           # teleoperation control loop
sensapex:
  address: 169.254.255.255
  group: 0
manipulators:
  left:
    device_id: 1
    max_speed_um_s: 1500
    max_acceleration_um_s2: 10000
    workspace_min_ticks: [500, 500, 0]
    workspace_max_ticks: [19500, 19500, 20000]
  right:
    device_id: 2
    max_speed_um_s: 1500
    max_acceleration_um_s2: 10000
    workspace_min_ticks: [500, 500, 0]
    workspace_max_ticks: [19500, 19500, 20000]
haptics:
  left: {name: Left Touch}
  right: {name: Right Touch}
camera:
  source: 0               # or a device path such as /dev/video2
  width: 1280
  height: 960
  fps: 30
  fourcc: MJPG
  um_per_px: 5.0          # image scale at the sample (stage micrometer); the phase labeller uses it
mapping:
  left:
    scale_ticks_per_mm: 200          # 1 mm of hand motion -> 200 ticks
    axis_matrix: [[1, 0, 0], [0, 0, 1]]   # hand x -> x, hand z (towards you) -> y
    clutch_button: 1                 # hold the first stylus button to move the arm
    deadband_mm: 0.05
    workspace_min_ticks: [500, 500]
    workspace_max_ticks: [19500, 19500]
    max_speed_ticks_s: 1500
  right:
    scale_ticks_per_mm: 200
    axis_matrix: [[1, 0, 0], [0, 0, 1]]
    clutch_button: 1
    deadband_mm: 0.05
    workspace_min_ticks: [500, 500]
    workspace_max_ticks: [19500, 19500]
    max_speed_ticks_s: 1500
episode_button: 2         # the second stylus button starts / ends an episode (0 = keyboard only)
