# Unitree Go2 (sport-mode interface) and head-mounted RealSense D435i-like camera.
# Published figures: standing ~0.70 x 0.31 x 0.40 m, ~15 kg. Loaded into models.go2.params.Go2Params
# with yaml_load_typed: every key must be a field of that dataclass.
footprint:               # the collision box of go2.sdf: the one definition of the robot's size
  length: 0.70           # m, along x (forward)
  width: 0.31            # m
# Derived (models/go2/params.py): circumscribed radius = half-diagonal 0.383 m (the disc the box
# sweeps turning in place; Go2Params.planning_radius), inscribed radius 0.155 m.
body_height: 0.40        # m, standing height of the whole robot (top of the body)
mass: 15.0               # kg
limits:
  vx_min: -0.5           # m/s
  vx_max: 1.0            # m/s
  vy_max: 0.3            # m/s (|vy|)
  wz_max: 1.0            # rad/s (|wz|)
  ax_max: 1.0            # m/s^2, used by the local planner's ruckig limits
  ay_max: 0.6            # m/s^2
  alpha_max: 2.0         # rad/s^2
  jerk_max: 4.0          # m/s^3 (and rad/s^3)
navigation_speed: 0.5    # m/s, cap used by the navigator (DESIGN.md section 5)
response_time_constant: 0.1   # s, first-order tracking of velocity commands
camera:
  x: 0.30                # m, forward of the base centre (head)
  y: 0.0
  z: 0.45                # m above the floor
  pitch_deg: 0.0         # positive looks down
  width: 640
  height: 480
  hfov_deg: 69.0
  depth_min: 0.2         # m
  depth_max: 5.0         # m
lidar:                   # the 4D LiDAR L1 (hemispherical, 360 x 90 deg); mount and tilt are a modelling choice
  x: 0.29                # m, the front face of the head
  y: 0.0
  z: 0.28                # m above the floor (the chin)
  axis_pitch_deg: 0.0    # hemisphere axis: forward, tilted down by this
  range_min: 0.05        # m
  range_max: 5.0         # m kept (the L1 reaches 30 m)
  rate_hz: 10.0          # scans per second (the L1: ~11 Hz)
