# The collision monitor's parameters (systems/control/collision_monitor.py, CollisionMonitorConfig;
# loaded with yaml_load_typed: every key must be a field). This file is the defaults with the monitor
# enabled: `--collision-monitor systems/control/collision_monitor.yaml` = `--collision-monitor on`.
enabled: true
period: 0.04             # s, tick (25 Hz) on the plant's 0.02 s grid
mode: zones              # zones | ttc
stop_margin: 0.03        # m, stop zone = the go2.yaml footprint box grown by this
stop_horizon_s: 0.4      # s
slow_margin: 0.06        # m, slow-down zone
slow_horizon_s: 1.0      # s
slow_factor: 1.0
ttc_s: 1.0               # s, ttc mode: no stop-zone contact sooner than this
min_scale: 0.2           # ttc mode: below this scale, stop
approach_tolerance: 0.005  # m
sample_spacing: 0.04     # m
max_samples: 40
pixel_stride: 4
floor_clearance: 0.05    # m
height_margin: 0.05      # m above go2.yaml body_height
max_range: 3.0           # m
memory_time_s: 8.0       # s
memory_resolution: 0.03  # m
memory_radius: 3.0       # m
depth_max: 5.0           # m (go2.yaml camera depth_max)
dropout_fraction: 0.3
frame_timeout_s: 0.35    # s
fault_slow_factor: 0.4
max_odometry_jump: 0.3   # m and rad per tick
unseen_action: none      # none | slow | stop: a sweep into floor no frame has shown (BUILD_NOTES)
free_resolution: 0.05    # m
unseen_min_cells: 2
unseen_slow_factor: 0.4
use_lidar: true          # the simulated station builds its L1 LiDAR for the monitor
scan_timeout_s: 0.35     # s, no scan for this long: stale_scan fault
planner_layer: true      # the memory's near points are OCCUPIED in the local planner's map (obstacle_layer.py)
planner_layer_radius: 1.0  # m
planner_layer_travel_m: 3.0  # m walked after a layer cell was last seen, then dropped
