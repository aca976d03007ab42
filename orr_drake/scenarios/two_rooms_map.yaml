# The static world from a ROS map_server map (maps/two_rooms.yaml, drawn by
# examples/make_example_map.py): two 6 m x 8 m rooms joined by a 1.1 m door, a desk, a
# pillar and a cabinet. The room is the map's extent with its lower-left corner at (0, 0)
# (map frame x - origin_x, y - origin_y). Start in the left room, goal in the right one,
# three pedestrians and a little furniture drawn on the map's free cells.
name: two_rooms_map
description: ROS occupancy-grid map (two rooms, one door), 3 pedestrians, furniture 0.05 /m^2
control_period_s: 0.05
world:
  friction: [0.55, 0.65]
  illumination_lux: 800
static:
  map: maps/two_rooms.yaml
  density: 0.05
  min_gap: 0.15
  kinds:
    - {name: chair, shape: circle, size: [0.15, 0.25], weight: 1.0}
pedestrians:
  count: 3
  speed: [0.5, 1.2]
  radius: 0.25
sensors:
  lidar: {beams: 360, range_max: 10.0, sigma: 0.02}
  detector: {fov_deg: 87.0, range_max: 8.0}
  imu: {drift_deg_s: 0.0, noise_deg_s: 0.05}
task:
  start_regions: [{center: [3.0, 2.2], size: [4.8, 3.0]}]
  goal_regions: [{center: [9.4, 6.2], size: [4.8, 3.0]}]
  min_distance: 5.0
  goal_tolerance: 0.3
  time_limit_s: 60.0
  clearance: 0.5
