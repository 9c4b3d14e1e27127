"""
The ROS side of the package that is not a node.

message conversions (numpy <-> ROS messages, the PointCloud2 wire formats of primitives, distances
and control points), QoS profiles and the Fast DDS profile, typed node parameters from the YAML
schemas, and the perception-output seam (one frame's result as the messages perception_node
publishes).

Modules: ``conversions``, ``qos``, ``parameters``, ``perception_output``. The core never imports
this package (test_import_graph.py); the nodes, tools and the demo do.
"""
