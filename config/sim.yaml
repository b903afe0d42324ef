# The fake robot (sim/world.py behind ROS topics) and the explorer driving it, with simulated time.
#   fake_robot --ros-args --params-file config/sim.yaml
#   explorer   --ros-args --params-file config/sim.yaml
# (installed with colcon: ros2 run frontier_tree_explorer fake_robot --ros-args --params-file ...)
# Both nodes run on /clock published by the fake robot, so real_time_factor > 1 runs faster
# than real time. `frontier-tree-demo` starts both (with these values) and scores the result.
fake_robot:
  ros__parameters:
    map: small_room                   # a map_server YAML path or: hall | office | small_room
    start_index: 0                    # the start_index-th of sim.maps.start_poses (if no start_pose)
    # start_pose: [0.0, 0.0, 0.0]     # [x m, y m, theta rad] in the map, overrides start_index
    real_time_factor: 3.0             # simulated seconds per wall second
    publish_clock: true               # publish /clock and stamp with simulated time
    odom_frame: odom
    base_frame: base_link
    node.cmd_vel_type: twist          # must match the explorer's
    # the robot (limits the simulator enforces) and its scanners (mounting poses as the explorer's)
    robot.radius: 0.27
    robot.max_linear_speed: 0.4
    robot.max_angular_speed: 1.0
    robot.max_linear_accel: 0.5
    robot.max_angular_accel: 1.5
    scan.front_mount: [0.13, 0.0, 0.0]
    scan.rear_mount: [-0.13, 0.0, 3.141592653589793]
    sim.scanner_fov_deg: 240.0        # each scanner [deg]
    sim.scanner_beams: 682
    sim.scanner_max_range: 8.0        # [m] (the paper's simulation)
    sim.range_noise_std: 0.01         # [m]
    sim.odometry_noise: true
    sim.seed: 0
    sim.dt: 0.05                      # integration step [s]
    sim.scan_rate: 10.0               # [Hz]
    odometry_noise.translation_per_m: 0.02
    odometry_noise.rotation_per_m: 0.005
    odometry_noise.rotation_per_rad: 0.01

explorer:
  ros__parameters:
    use_sim_time: true
    node.cmd_vel_type: twist
    node.output_dir: exploration_output
    scan.front_mount: [0.13, 0.0, 0.0]
    scan.rear_mount: [-0.13, 0.0, 3.141592653589793]
    scan.max_range: 8.0
