"""ROS 2 nodes: thin glue around core/ and sim/."""
