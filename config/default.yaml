# Defaults of the explorer node: every parameter of the core schema (core/config.py), written as
# flat dotted names under ros__parameters. The node declares exactly these names, with these
# defaults; an invalid value is refused at start with a message naming it.
#   ros2 run frontier_tree_explorer explorer --ros-args --params-file config/default.yaml
# Arrays must be written with floats (0.0, not 0): rcl reads a YAML sequence as one type.
explorer:
  ros__parameters:
    # P3-DX body and motion limits
    robot.radius: 0.27                # circumscribed radius [m]
    robot.inflation_margin: 0.08      # extra clearance from obstacles when planning [m]
    robot.max_linear_speed: 0.4       # [m/s] (P3-DX top speed 1.2)
    robot.max_angular_speed: 1.0      # [rad/s]
    robot.max_linear_accel: 0.5       # [m/s^2]
    robot.max_angular_accel: 1.5      # [rad/s^2]
    # the two scanners: mounting poses [x m, y m, theta rad] in the robot frame
    scan.front_mount: [0.13, 0.0, 0.0]
    scan.rear_mount: [-0.13, 0.0, 3.141592653589793]
    scan.max_range: 8.0               # readings beyond are not points [m]
    scan.clear_out_of_range: true     # a reading with no return clears free space to max_range
    # local log-odds grids (paper 3.1)
    grid.resolution: 0.05             # [m]
    grid.margin: 1.0                  # local grid half-side = scan.max_range + margin [m]
    grid.log_odds_occupied: 0.85
    grid.log_odds_free: -0.4
    grid.log_odds_min: -4.0
    grid.log_odds_max: 4.0
    grid.occupied_probability: 0.65
    grid.free_probability: 0.42
    # frontier nodes (polar histogram)
    frontier.bin_width_deg: 5.0       # [deg]
    frontier.min_group_cells: 16     # shorter groups (extent under 0.8 m) are dropped
    frontier.standoff: 0.5            # [m]
    # loop closing (paper 3.2)
    loop_closing.max_bhattacharyya: 0.3   # candidate gate (eq. 2; paper 0.12, calibrated on the set)
    loop_closing.min_matching_ratio: 0.85
    loop_closing.correspondence_distance: 0.1   # [m]
    loop_closing.voxel_pyramid: [0.5, 0.25, 0.1, 0.05]   # [m], coarse to fine
    loop_closing.max_candidates: 5
    loop_closing.max_candidate_distance: 4.0    # [m]
    loop_closing.max_translation_correction: 1.5   # reject a match this far from the estimate [m]
    loop_closing.max_rotation_correction: 0.5      # ... this far off in heading [rad]
    loop_closing.min_tracking_ratio: 0.75          # localization while moving: Cor above this
    loop_closing.max_tracking_translation: 0.5     # [m]
    loop_closing.max_tracking_rotation: 0.2        # [rad]
    # explored-known test (eq. 5)
    known.entropy_window: 7           # [cells], odd
    known.entropy_limit: 5.0          # [nats]
    known.min_view_gain: 0.0          # [m^2] > 0: a target that could see less unknown is skipped
    # final map refinement: pose graph over pairwise matches of nearby nodes (beyond the paper)
    refine.enabled: true
    refine.max_pair_distance: 6.0     # match every two visited nodes closer than this [m]
    refine.min_ratio: 0.5             # accept a pair's match with Cor (eq. 3) above this, or ...
    refine.min_consistent_points: 100 # ... with this many points matched each way, and ...
    refine.min_consistency: 0.9       # ... this share of matched / (matched + seen through)
    refine.max_correction_m: 0.3      # ... within this of the current relative pose [m]
    refine.max_correction_rad: 0.1    # ... and this in heading [rad]
    refine.rounds: 2                  # match and solve this often, ICP from the last round's poses
    refine.workers: 0                 # processes matching the pairs (0: one per core, 1: none)
    refine.match_ahead: true          # match them while exploring, in a process of their own
    refine.voxel_pyramid: [0.25]      # a pair's kiss-icp voxel sizes [m], then point-to-line
    # keyframes: scans kept between nodes, odometry between them
    refine.keyframe_spacing: 2.0      # keep one every this much driving [m]
    refine.keyframe_node_matches: 4   # match each with this many nearest nodes (0: no keyframes)
    refine.keyframe_matches: 2        # ... and with this many nearest other keyframes
    refine.keyframe_radius: 6.0       # ... within this distance [m]
    # odometry noise model (covariance of actual edges)
    odometry_noise.translation_per_m: 0.02
    odometry_noise.rotation_per_m: 0.005
    odometry_noise.rotation_per_rad: 0.01
    # target selection
    explore.strategy: bfs             # bfs | dfs | nearest
    explore.bfs_fallback: nearest     # BFS after siblings and the parent: nearest | depth node
    explore.induce_from_last_sibling: true  # BFS: close the parent's loop from its last child when it can
    explore.merge_only_child: true    # BFS: an only child's map joins its parent's without the return
    explore.induce_from_keyframes: false  # BFS: close a parent's loop from a scan taken near it
    explore.map_distances: false      # nearest targets by distance on the robot's local map
    explore.max_steps: 400
    explore.potential_scale: 3.0
    explore.gain_scale: 1.0
    explore.min_frontier_size: 0.75   # [m]
    # the node itself
    node.cmd_vel_type: twist          # twist | twist_stamped
    node.goals_only: false            # only publish goal_pose and wait for arrival (Nav2)
    node.sensor_timeout: 0.5          # zero velocity when a scan or odometry is older [s]
    node.collision_distance: 0.35     # stop and replan when an obstacle is this near ahead [m]
    node.goal_tolerance: 0.15         # [m]
    node.status_period: 2.0           # progress log and status rate [s]
    node.output_dir: exploration_output
    node.frame_id: map
    node.autostart: true
