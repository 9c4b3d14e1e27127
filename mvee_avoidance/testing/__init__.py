"""
Test support, for the package's own tests and for anyone building on it.

uniformly random rotations (``geometry``), exact depth images of capsule scenes (``scenes``), a
logger that records what a node logs (``recording``), the default arm, built once (``arm``), and
16-bit depth PNGs read as metres (``depth_images``).
Nothing here imports ROS; the node rig the node tests share is test/node_rig.py.
"""
from mvee_avoidance.testing.arm import default_arm_model
from mvee_avoidance.testing.depth_images import load_depth_mm
from mvee_avoidance.testing.geometry import random_rotation
from mvee_avoidance.testing.recording import RecordingLogger
from mvee_avoidance.testing.scenes import distance_to_capsules, render_capsules

__all__ = ['RecordingLogger', 'default_arm_model', 'distance_to_capsules', 'load_depth_mm',
           'random_rotation', 'render_capsules']
