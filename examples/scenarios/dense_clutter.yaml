# Dense static clutter in the spirit of the BARN benchmark: a 6 m x 10 m room whose middle
# 6 m x 6 m is packed with small posts and crates at ~0.95 obstacles per square metre, gaps
# down to 5 cm. The
# generator keeps a collision-free route from start to goal for the robot's radius; most
# gaps on it are a few centimetres wider than the robot. No one moves: every failure here
# is the local planner's (robust-navigation issue: deadlock in clutter).
name: dense_clutter
description: 6x10 m room, 6x6 m of static clutter at ~0.95 obstacles/m^2, 5 cm gaps, nobody moving
control_period_s: 0.05
world:
  size: [6.0, 10.0]
  friction: [0.55, 0.65]
  illumination_lux: 800
static:
  density: [0.9, 1.0]
  min_gap: 0.05
  regions: [{center: [3.0, 5.0], size: [6.0, 6.0]}]
  kinds:
    - {name: bollard, shape: circle, size: [0.15, 0.3], weight: 0.6}
    - {name: cabinet, shape: box, size: [0.3, 0.7], weight: 0.4}
pedestrians:
  count: 0
robots:
  count: 0
sensors:
  lidar: {beams: 360, range_max: 10.0, sigma: 0.02}
task:
  start_regions: [{center: [3.0, 1.0], size: [5.0, 1.6]}]
  goal_regions: [{center: [3.0, 9.0], size: [5.0, 1.6]}]
  min_distance: 7.0
  time_limit_s: 60.0
  clearance: 0.5
