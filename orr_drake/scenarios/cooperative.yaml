# Multi-robot cooperative scene of the paper's real-world tests (section 4.1.2): a
# 15 m x 20 m laboratory with four robots whose targets conflict, three pedestrians and
# four static obstacles.
#
# As a single-robot scene (the default, fleet.size 1) the three other robots are ORCA agents
# shuttling between the two ends of the lab, where our start and goal lie, so their routes
# cross ours; ORCA keeps them 0.6 m (centre to centre) from ours.
#
# With `orr-nav run cooperative --robots 4` (fleet.size 4) all four robots are ours, each
# with its whole stack in one diagram (the ORCA robots make room: replace_orca_robots), on
# the antipodal pattern: evenly spaced on a 6 m circle around the lab's centre, each driving
# to the point opposite its start, so every pair of routes crosses. Each keeps the paper's
# inter-robot distance of >= 0.8 m from the robots it senses (controllers/separation.py),
# and the fleet monitor measures it from ground truth.
name: cooperative
description: 15x20 m lab, 4 robots with conflicting targets, 3 pedestrians, 4 static obstacles
control_period_s: 0.05
world:
  size: [15.0, 20.0]
  friction: [0.5, 0.6]
  illumination_lux: 600
static:
  fixed_boxes:
    - {center: [4.0, 7.0], size: [1.6, 0.8]}
    - {center: [11.0, 7.0], size: [1.6, 0.8]}
    - {center: [4.0, 13.0], size: [1.6, 0.8]}
    - {center: [11.0, 13.0], size: [1.6, 0.8]}
pedestrians:
  count: 3
  speed: [0.5, 1.2]
  radius: 0.25
robots:
  count: 3
  speed: [0.4, 0.8]
  radius: 0.25
  regions:
    - {center: [7.5, 2.0], size: [13.0, 3.0]}
    - {center: [7.5, 18.0], size: [13.0, 3.0]}
sensors:
  lidar: {beams: 360, range_max: 10.0, sigma: 0.02}
task:
  start_regions: [{center: [7.5, 1.5], size: [12.0, 2.0]}]
  goal_regions: [{center: [7.5, 18.5], size: [12.0, 2.0]}]
  min_distance: 15.0
  time_limit_s: 60.0
  clearance: 0.6
fleet:
  size: 1
  pattern: antipodal
  circle_radius: 6.0
  jitter: 0.3
  min_separation: 0.8
  replace_orca_robots: true
