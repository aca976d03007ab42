# Campus road of the paper's real-world tests (section 4.1.2): 25 m x 40 m asphalt with
# curbs, two low-speed electric vehicles, friction 0.28-0.32.
name: campus
description: 25x40 m campus road, asphalt and curbs, 2 slow electric vehicles, friction 0.28-0.32
control_period_s: 0.05
world:
  size: [25.0, 40.0]
  friction: [0.28, 0.32]
  illumination_lux: [700, 1200]
static:
  density: [0.02, 0.04]
  regions:
    - {center: [4.5, 20.0], size: [9.0, 40.0]}
    - {center: [20.5, 20.0], size: [9.0, 40.0]}
  kinds:
    - {name: tree, shape: circle, size: [0.2, 0.4], weight: 0.5}
    - {name: bollard, shape: circle, size: [0.1, 0.15], weight: 0.3}
    - {name: bench, shape: box, size: [0.5, 1.5], weight: 0.2}
  fixed_boxes:
    # Curbs along both sides of the road, with ramps at y 9-11, 19-21 and 29-31.
    - {center: [9.5, 4.5], size: [0.2, 9.0]}
    - {center: [9.5, 15.0], size: [0.2, 8.0]}
    - {center: [9.5, 25.0], size: [0.2, 8.0]}
    - {center: [9.5, 35.5], size: [0.2, 9.0]}
    - {center: [15.5, 4.5], size: [0.2, 9.0]}
    - {center: [15.5, 15.0], size: [0.2, 8.0]}
    - {center: [15.5, 25.0], size: [0.2, 8.0]}
    - {center: [15.5, 35.5], size: [0.2, 9.0]}
vehicles:
  count: 2
  speed: [0.8, 1.5]
  radius: 0.8
  routes:
    - [[14.0, 1.5], [14.0, 38.5], [11.0, 38.5], [11.0, 1.5]]
sensors:
  lidar: {beams: 360, range_max: 20.0, sigma: 0.02}
  detector: {fov_deg: 87.0, range_max: 15.0}
task:
  start_regions: [{center: [4.0, 20.0], size: [6.0, 30.0]}]
  goal_regions: [{center: [21.0, 20.0], size: [6.0, 30.0]}]
  min_distance: 16.0
  time_limit_s: 100.0
  clearance: 0.6
