"""Pure-numpy core: camera, segmentation, thinning, skeleton, primitives, geometry, kinematics, mvee. Never imports ROS."""
