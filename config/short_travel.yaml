# Shorter exploration, beyond the paper: a target from which a 360 degree scan could see less
# than 1 m^2 of unknown area on the map seen so far is skipped (known.min_view_gain). Headless,
# BFS over the benchmark set and the bundled maps: 0.811 of the default travel (hall 464 m
# against 569 m), 125 of 140 runs at coverage 0.99 against 126 (docs/RESULTS.md, twenty-fourth
# session). Measured with 8 m scanners only. For BFS: DFS with it drove less still but lost
# completeness (114 of 140 at 0.99 against 121), and the paper's comparison (Table 2) is made
# with the defaults. An overlay: add it after the robot's file.
#   frontier-tree-sim --map hall --params config/short_travel.yaml
#   ros2 run frontier_tree_explorer explorer --ros-args --params-file config/p3dx.yaml \
#     --params-file config/short_travel.yaml
explorer:
  ros__parameters:
    known.min_view_gain: 1.0          # [m^2]
