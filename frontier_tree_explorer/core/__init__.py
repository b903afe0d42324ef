"""The ROS-free core: geometry, scans, grids, frontiers, planning, matching, tree, strategies."""
