# Outdoor semi-structured scene of the paper (section 4.1.1): a 30 m x 40 m park road
# with 2-6 vehicles on a preset route, green belts and curbs, light varying 500-1500 lx.
# The robot starts on the west side and must cross the road through a belt gap.
name: outdoor_semistructured
description: 30x40 m park road, 2-6 vehicles on a route (1.5-3 m/s), curbs, belts, 500-1500 lx
control_period_s: 0.05
world:
  size: [30.0, 40.0]
  friction: [0.5, 0.7]
  illumination_lux: [500, 1500]
  illumination_period_s: 120.0
static:
  density: [0.03, 0.06]
  regions:
    - {center: [4.5, 20.0], size: [9.0, 40.0]}
    - {center: [25.5, 20.0], size: [9.0, 40.0]}
  kinds:
    - {name: tree, shape: circle, size: [0.2, 0.4], weight: 0.5}
    - {name: bench, shape: box, size: [0.5, 1.6], weight: 0.3}
    - {name: lamp_post, shape: circle, size: [0.1, 0.15], weight: 0.2}
  fixed_boxes:
    # Green belts along the road, with crossings at y 12-15 and 25-28.
    - {center: [9.75, 8.0], size: [1.5, 8.0]}
    - {center: [9.75, 20.0], size: [1.5, 10.0]}
    - {center: [9.75, 32.0], size: [1.5, 8.0]}
    - {center: [20.25, 8.0], size: [1.5, 8.0]}
    - {center: [20.25, 20.0], size: [1.5, 10.0]}
    - {center: [20.25, 32.0], size: [1.5, 8.0]}
    # Curbs of planting beds on either side.
    - {center: [5.0, 10.0], size: [0.2, 8.0]}
    - {center: [5.0, 28.0], size: [0.2, 12.0]}
    - {center: [25.0, 14.0], size: [0.2, 16.0]}
    - {center: [25.0, 31.0], size: [0.2, 6.0]}
vehicles:
  count: [2, 6]
  speed: [1.5, 3.0]
  radius: 0.9
  routes:
    - [[16.5, 2.0], [16.5, 38.0], [13.5, 38.0], [13.5, 2.0]]
sensors:
  lidar: {beams: 360, range_max: 20.0, sigma: 0.02}
  detector: {fov_deg: 87.0, range_max: 15.0}
  imu: {drift_deg_s: 0.0, noise_deg_s: 0.05}
task:
  start_regions: [{center: [3.0, 20.0], size: [4.0, 30.0]}]
  goal_regions: [{center: [27.0, 20.0], size: [4.0, 30.0]}]
  min_distance: 22.0
  goal_tolerance: 0.3
  time_limit_s: 120.0
  clearance: 0.6
