# Pioneer P3-DX with two Hokuyo URG-04LX scanners (240 deg, 0.36 deg steps, 5.6 m), one facing
# forward and one backward. Only the values that differ from config/default.yaml are set here.
#
# Scanners: run two urg_node instances (blocks below); each publishes `scan`, remapped to the
# explorer's inputs:
#   ros2 run urg_node urg_node_driver --ros-args -r __node:=urg_front -r scan:=scan_front \
#     --params-file config/p3dx.yaml
#   ros2 run urg_node urg_node_driver --ros-args -r __node:=urg_rear -r scan:=scan_rear \
#     --params-file config/p3dx.yaml
# (or leave urg_node on `scan` and remap the explorer: -r scan_front:=/front/scan ...)
#
# Driver and cmd_vel type:
#   pioneer_ros2 (ARIA based)      -> takes geometry_msgs/TwistStamped on cmd_vel: twist_stamped
#   ros2aria, p2os2 (p2os_driver)  -> take geometry_msgs/Twist on cmd_vel:          twist
# All of them publish nav_msgs/Odometry on `odom`.
#   ros2 run frontier_tree_explorer explorer --ros-args --params-file config/p3dx.yaml
explorer:
  ros__parameters:
    robot.radius: 0.27                # P3-DX 0.455 m x 0.381 m: circumscribed radius [m]
    robot.inflation_margin: 0.08      # [m]
    robot.max_linear_speed: 0.4       # exploration speed [m/s]
    robot.max_angular_speed: 1.0      # [rad/s]
    robot.max_linear_accel: 0.5       # [m/s^2]
    robot.max_angular_accel: 1.5      # [rad/s^2]
    # mounting poses [x m, y m, theta rad] of the scanners' frames in base_link: measure them
    # on your robot (here: front URG on the top plate's front edge, rear URG at the back, facing
    # backward)
    scan.front_mount: [0.17, 0.0, 0.0]
    scan.rear_mount: [-0.20, 0.0, 3.141592653589793]
    scan.max_range: 5.6               # URG-04LX range [m]
    scan.clear_out_of_range: false    # the URG-04LX reports errors as short ranges, not inf
    grid.margin: 1.0                  # local grids 2 x (5.6 + 1.0) m wide
    # loop closing: the paper's 0.85 belongs to 8 m scans; at 5.6 m on real walls (FR079 and
    # ACES logs, bench/calibrate_loop_closing.py) 0.75 keeps false acceptance near 0 with about
    # half the revisits accepted; the odometry gate rejects the rest of the look-alikes
    loop_closing.min_matching_ratio: 0.75
    node.cmd_vel_type: twist_stamped  # pioneer_ros2; set `twist` for ros2aria or p2os2
    node.goals_only: false            # true: only publish goal_pose (drive with Nav2)
    node.sensor_timeout: 0.5          # [s]
    node.collision_distance: 0.35     # [m] ahead of the bumper corridor
    node.goal_tolerance: 0.15         # [m]
    node.output_dir: exploration_output
    node.frame_id: map

# urg_node parameters for the two scanners (serial URG-04LX; udev names are examples)
urg_front:
  ros__parameters:
    serial_port: /dev/ttyACM0
    serial_baud: 115200
    laser_frame_id: laser_front
    angle_min: -2.0944                # -120 deg [rad]
    angle_max: 2.0944                 # +120 deg [rad]
    publish_intensity: false
urg_rear:
  ros__parameters:
    serial_port: /dev/ttyACM1
    serial_baud: 115200
    laser_frame_id: laser_rear
    angle_min: -2.0944
    angle_max: 2.0944
    publish_intensity: false
