# Indoor dynamic scene of the paper (section 4.1.1): a 10 m x 15 m room with dense
# furniture, 3-8 pedestrians walking to random goals and 2 other autonomous robots.
name: indoor_dynamic
description: 10x15 m room, dense furniture (0.3-0.6 /m^2), 3-8 pedestrians, 2 robots, 800 lx
control_period_s: 0.05
world:
  size: [10.0, 15.0]
  friction: [0.55, 0.65]
  illumination_lux: 800
static:
  density: [0.3, 0.6]
  min_gap: 0.15
  kinds:
    - {name: chair, shape: circle, size: [0.15, 0.25], weight: 0.5}
    - {name: table, shape: box, size: [0.5, 1.0], weight: 0.3}
    - {name: cabinet, shape: box, size: [0.4, 0.8], weight: 0.2}
pedestrians:
  count: [3, 8]
  speed: [0.5, 1.2]
  radius: 0.25
robots:
  count: 2
  speed: [0.4, 0.8]
  radius: 0.25
sensors:
  lidar: {beams: 360, range_max: 10.0, sigma: 0.02}
  detector: {fov_deg: 87.0, range_max: 8.0}
  imu: {drift_deg_s: 0.0, noise_deg_s: 0.05}
task:
  start_regions: [{center: [5.0, 1.5], size: [9.0, 2.0]}]
  goal_regions: [{center: [5.0, 13.5], size: [9.0, 2.0]}]
  min_distance: 10.0
  goal_tolerance: 0.3
  time_limit_s: 60.0
  clearance: 0.6
