# A crowd that does not see the robot: 6 people at 0.8-1.2 m/s walking to random goals in
# a 10 m x 10 m hall as if the robot were not there (pedestrians.see_robot: false). Only
# the robot can avoid a collision (robust-navigation issue: evasive action against people
# who do not yield). CrowdNav's invisible setting, with random goals instead of a circle.
name: blind_crowd
description: 10x10 m hall, 6 people blind to the robot at 0.8-1.2 m/s, a few chairs
control_period_s: 0.05
world:
  size: [10.0, 10.0]
  friction: [0.55, 0.65]
  illumination_lux: 800
static:
  density: [0.02, 0.04]
  kinds:
    - {name: chair, shape: circle, size: [0.2, 0.25], weight: 1.0}
pedestrians:
  count: 6
  speed: [0.8, 1.2]
  radius: 0.25
  see_robot: false
robots:
  count: 0
sensors:
  lidar: {beams: 360, range_max: 10.0, sigma: 0.02}
# People here do not yield: predict them and get out of their way (off by default, where
# people yield it only costs time; docs/scenarios.md).
navigation:
  evasion: true
task:
  start_regions: [{center: [5.0, 1.2], size: [8.0, 1.6]}]
  goal_regions: [{center: [5.0, 8.8], size: [8.0, 1.6]}]
  min_distance: 7.0
  time_limit_s: 40.0
  clearance: 0.5
