# Two rooms joined by two doors 1.0-1.2 m wide in a partition, with people walking through
# them: the global path runs through one door, D* Lite's detour through the other, and a
# person crossing the chosen door tempts the path selector to switch (robust-navigation
# issue: flip-flop between routes, reversing into a door jamb).
name: doorways
description: two 6x8 m rooms joined by two 1.0-1.2 m doors, 4 pedestrians walking through them
control_period_s: 0.05
world:
  size: [12.0, 8.0]
  friction: [0.55, 0.65]
  illumination_lux: 600
static:
  density: [0.05, 0.08]
  regions:
    - {center: [2.5, 4.0], size: [4.0, 7.0]}
    - {center: [9.5, 4.0], size: [4.0, 7.0]}
  kinds:
    - {name: chair, shape: circle, size: [0.2, 0.25], weight: 0.6}
    - {name: desk, shape: box, size: [0.5, 1.0], weight: 0.4}
  fixed_boxes:
    # Partition at x = 6 (0.15 m thick): doors at y 1.8-2.9 (1.1 m) and 5.6-6.75 (1.15 m).
    - {center: [6.0, 0.9], size: [0.15, 1.8]}
    - {center: [6.0, 4.25], size: [0.15, 2.7]}
    - {center: [6.0, 7.375], size: [0.15, 1.25]}
pedestrians:
  count: 4
  speed: [0.5, 1.0]
  radius: 0.25
robots:
  count: 0
sensors:
  lidar: {beams: 360, range_max: 10.0, sigma: 0.02}
task:
  start_regions: [{center: [1.5, 4.0], size: [2.0, 6.0]}]
  goal_regions: [{center: [10.5, 4.0], size: [2.0, 6.0]}]
  min_distance: 8.0
  time_limit_s: 80.0
  clearance: 0.5
