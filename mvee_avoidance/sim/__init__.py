"""pybullet simulation: world, people, synthetic Kinect. No ROS."""
