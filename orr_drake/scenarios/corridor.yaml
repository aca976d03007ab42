# Laboratory corridor of the paper's real-world tests (section 4.1.2): 8 m x 20 m, flat
# floor (friction 0.35-0.45), three randomly moving pedestrians.
name: corridor
description: 8x20 m corridor, 3 pedestrians, benches and cabinets along the walls, friction 0.35-0.45
control_period_s: 0.05
world:
  size: [8.0, 20.0]
  friction: [0.35, 0.45]
  illumination_lux: 600
static:
  density: [0.3, 0.5]
  regions:
    - {center: [0.7, 10.0], size: [1.4, 16.0]}
    - {center: [7.3, 10.0], size: [1.4, 16.0]}
  kinds:
    - {name: bench, shape: box, size: [0.4, 1.2], weight: 0.5}
    - {name: cabinet, shape: box, size: [0.4, 0.8], weight: 0.3}
    - {name: plant, shape: circle, size: [0.15, 0.3], weight: 0.2}
pedestrians:
  count: 3
  speed: [0.5, 1.2]
  radius: 0.25
robots:
  count: 0
sensors:
  lidar: {beams: 360, range_max: 10.0, sigma: 0.02}
  detector: {fov_deg: 87.0, range_max: 8.0}
task:
  start_regions: [{center: [4.0, 1.2], size: [5.0, 1.6]}]
  goal_regions: [{center: [4.0, 18.8], size: [5.0, 1.6]}]
  min_distance: 15.0
  time_limit_s: 60.0
  clearance: 0.6
