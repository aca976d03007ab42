# CrowdNav's test protocol (Chen et al., ICRA 2019; github.com/vita-epfl/CrowdNav,
# crowd_nav/configs/env.config): five humans on a circle of radius 4 m, each walking to the
# antipode of its jittered start at 1 m/s (radius 0.3 m), blind to the robot (CrowdNav's
# "invisible" setting: robot.visible = false); the robot (radius 0.3 m, 1 m/s) from (0, -4)
# to (0, 4) facing the goal, 25 s time limit. CrowdNav has no walls: here the circle's
# centre is the middle of an empty 14 m x 14 m room, so the robot runs from (7, 3) to (7, 11).
# Differences that remain: our robot is a unicycle sensing with LiDAR and an 87 degree
# detector (CrowdNav's is holonomic and sees every human's position and velocity), our ORCA
# settings and its small walking jitter are ours, and our tick is 0.05 s (CrowdNav's 0.25 s).
# Variant: --set pedestrians.see_robot=true (CrowdNav's visible setting).
name: crowdnav_circle
description: "CrowdNav circle crossing: 5 humans blind to the robot, radius 4 m, 25 s"
control_period_s: 0.05
world:
  size: [14.0, 14.0]
  friction: 0.6
  illumination_lux: 800
pedestrians:
  count: 5
  speed: 1.0
  radius: 0.3
  see_robot: false
  pattern: circle_crossing
  circle_radius: 4.0
  pattern_jitter: 0.5
  at_goal: stop
robot:
  radius: 0.3
  v_max: 1.0
sensors:
  lidar: {beams: 360, range_max: 10.0, sigma: 0.02}
  detector: {fov_deg: 87.0, range_max: 8.0}
  imu: {drift_deg_s: 0.0, noise_deg_s: 0.05}
task:
  start: [7.0, 3.0, 1.5707963267948966]
  goal: [7.0, 11.0]
  goal_tolerance: 0.3
  time_limit_s: 25.0
  clearance: 0.3
