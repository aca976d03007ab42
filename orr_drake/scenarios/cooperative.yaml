# Multi-robot cooperative scene of the paper's real-world tests (section 4.1.2): a
# 15 m x 20 m laboratory with four robots (ours and three others) whose targets conflict,
# three pedestrians and four static obstacles. The other robots shuttle between the two
# ends of the lab, where our start and goal lie, so their routes cross ours. The paper's
# inter-robot distance constraint (>= 0.8 m) is not enforced: ORCA keeps the other
# robots 0.6 m (centre to centre) from ours, and the monitor counts contact only.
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
