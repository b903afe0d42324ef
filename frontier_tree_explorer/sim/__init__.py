"""The 2D simulator (no ROS): ground truth, P3-DX kinematics, ray-cast scanners, odometry."""
