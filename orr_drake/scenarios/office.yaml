# Office area of the paper's real-world tests (section 4.1.2): 15 m x 12 m with static
# partitions and desks and two moving obstacles.
name: office
description: 15x12 m office, partitions with doors, desks, 2 moving obstacles
control_period_s: 0.05
world:
  size: [15.0, 12.0]
  friction: [0.5, 0.6]
  illumination_lux: 500
static:
  density: [0.08, 0.12]
  kinds:
    - {name: desk, shape: box, size: [0.6, 1.4], weight: 0.7}
    - {name: chair, shape: circle, size: [0.2, 0.25], weight: 0.3}
  fixed_boxes:
    # Partition at x = 5 with a door at y 4.5-6.0; partition at x = 10 with a door at y 7.0-8.5.
    - {center: [5.0, 2.25], size: [0.1, 4.5]}
    - {center: [5.0, 9.0], size: [0.1, 6.0]}
    - {center: [10.0, 3.5], size: [0.1, 7.0]}
    - {center: [10.0, 10.25], size: [0.1, 3.5]}
pedestrians:
  count: 2
  speed: [0.4, 1.0]
  radius: 0.25
robots:
  count: 0
sensors:
  lidar: {beams: 360, range_max: 10.0, sigma: 0.02}
task:
  start_regions: [{center: [2.5, 6.0], size: [4.0, 10.0]}]
  goal_regions: [{center: [12.5, 6.0], size: [4.0, 10.0]}]
  min_distance: 8.0
  time_limit_s: 80.0
  clearance: 0.5
