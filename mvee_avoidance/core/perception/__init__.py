"""
Perception, METHOD.md sections 1-4.

depth image -> segmented obstacles -> Zhang-Suen skeleton -> capsules and bounding boxes -> tracked
primitives with velocities.

Modules:

- ``pipeline``: The perception pipeline: one depth frame in, obstacle primitives out (METHOD.md
sections 1-4).
- ``parameters``: The perception parameters: a typed, validated object read from
config/perception.yaml.
- ``segmentation``: Obstacle segmentation of a depth image (METHOD.md section 2).
- ``thinning``: Zhang-Suen thinning (METHOD.md section 3): bit-identical to the definition, and
fast.
- ``skeleton``: From a thinned mask to a 3-D skeleton with radii (METHOD.md section 4, first half).
- ``primitives``: Bounding primitives of an obstacle from its 3-D skeleton (METHOD.md section 4,
second half).
- ``occlusion``: What an obstacle may hide behind itself: capsules standing for its occlusion
shadow.
- ``tracking``: Obstacle identities and velocities across frames (for the controller's prediction).
- ``joint_history``: A short history of joint states, to self-filter an image with the arm's pose
at its stamp.
- ``frame_sync``: Which depth frame to work on, and when: the newest one, with the joint state
nearest its stamp.

Every public name of these modules is importable from this package.
"""

from mvee_avoidance.core.perception.pipeline import (ObstacleModel, PerceptionPipeline,
                                                     PerceptionResult, PerceptionParameters,
                                                     STAGES, model_obstacle)
from mvee_avoidance.core.perception.parameters import (ParameterSpec, default_config_path,
                                                       parameter_schema)
from mvee_avoidance.core.perception.segmentation import (BackgroundModel, ComponentCrop,
                                                         KeepOutZone, ObstacleSegmenter,
                                                         SegmentationResult, as_robot_segments,
                                                         classify_pixels, extract_component,
                                                         label_components, PIXEL_NO_READING,
                                                         PIXEL_DEPTH_EDGE, PIXEL_BACKGROUND,
                                                         PIXEL_OUTSIDE_WORKSPACE, PIXEL_ROBOT,
                                                         PIXEL_OBSTACLE)
from mvee_avoidance.core.perception.thinning import zhang_suen
from mvee_avoidance.core.perception.skeleton import (SkeletonGraph, skeleton_graph, prune_spurs,
                                                     extend_branch_ends, skeleton_chains,
                                                     douglas_peucker, window_median_depth,
                                                     lift_skeleton, lift_pixels, NODE_ISOLATED,
                                                     NODE_ENDPOINT, NODE_JUNCTION)
from mvee_avoidance.core.perception.primitives import (BoundingBox, MERGE_EXCESS_RATIO,
                                                       MERGE_MAX_EXCESS, MERGE_SUMMARY_TOLERANCE,
                                                       assemble_primitives, bounding_box,
                                                       capsule_links, capsule_spans,
                                                       chain_capsules, drop_contained_capsules,
                                                       merge_capsules, skeleton_capsules,
                                                       sphere_summary, split_spans_by_radius)
from mvee_avoidance.core.perception.occlusion import (robot_occlusion_depth, robot_samples,
                                                      shadow_capsules)
from mvee_avoidance.core.perception.tracking import (ObstacleTracker, TrackUpdate)
from mvee_avoidance.core.perception.joint_history import JointHistory, JointStateOutOfOrder
from mvee_avoidance.core.perception.frame_sync import FrameSync

__all__ = ['BackgroundModel', 'BoundingBox', 'ComponentCrop', 'FrameSync', 'JointHistory',
           'JointStateOutOfOrder', 'KeepOutZone',
           'MERGE_EXCESS_RATIO', 'MERGE_MAX_EXCESS', 'MERGE_SUMMARY_TOLERANCE', 'NODE_ENDPOINT',
           'NODE_ISOLATED', 'NODE_JUNCTION', 'ObstacleModel', 'ObstacleSegmenter',
           'ObstacleTracker', 'PIXEL_BACKGROUND', 'PIXEL_DEPTH_EDGE', 'PIXEL_NO_READING',
           'PIXEL_OBSTACLE', 'PIXEL_OUTSIDE_WORKSPACE', 'PIXEL_ROBOT', 'ParameterSpec',
           'PerceptionParameters', 'PerceptionPipeline', 'PerceptionResult', 'STAGES',
           'SegmentationResult', 'SkeletonGraph', 'TrackUpdate', 'as_robot_segments',
           'assemble_primitives', 'bounding_box', 'capsule_links', 'capsule_spans',
           'chain_capsules', 'classify_pixels', 'default_config_path', 'douglas_peucker',
           'drop_contained_capsules', 'extend_branch_ends', 'extract_component',
           'label_components', 'lift_pixels', 'lift_skeleton', 'merge_capsules', 'model_obstacle',
           'parameter_schema', 'prune_spurs', 'robot_occlusion_depth', 'robot_samples',
           'shadow_capsules', 'skeleton_capsules', 'skeleton_chains', 'skeleton_graph',
           'sphere_summary', 'split_spans_by_radius', 'window_median_depth', 'zhang_suen']
