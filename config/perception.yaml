# Parameters of perception (METHOD.md sections 1-4: every threshold of the depth -> primitives
# pipeline) and of perception_node.
#
# The schema vocabulary of generate_parameter_library, shared by every config/*.yaml schema
# (controller.yaml, perception.yaml, sim_node.yaml) and read by one loader and rule engine,
# mvee_avoidance.core.parameter_schema:
#   name:
#     type: double | int | bool | string | double_array
#     default_value: the value used when nothing overrides it
#     unit: m, s, px, Hz, frames, or "1" (dimensionless)
#     description: what it does
#     validation: rules that must all hold, e.g. bounds<>: [lo, hi] (inclusive), gt<>: [v],
#       gt_eq<>: [v], lt_eq<>: [v], one_of<>: [[a, b]], fixed_size<>: [n], element_bounds<>: [lo, hi]
#     read_only: true, for what is only read at start-up (optional)
# The `perception` namespace is the pipeline (mvee_avoidance.core.perception.parameters
# .PerceptionParameters); `perception_node` holds the node's own parameters. perception_node
# declares both as ROS parameters (descriptions, units and ranges in `ros2 param describe`,
# `perception_node --help`). A ROS 2 parameter file overriding some of them:
#   perception_node:
#     ros__parameters:
#       self_filter: false
#       radius_inflation: 0.02
perception_node:
  # The camera pose (the transform world_frame -> camera_frame, the camera's *optical* frame,
  # REP 103: x right, y down, z forward). Its defaults are not written here: they are the
  # simulator's default camera (config/sim.yaml cameras[0]; the empty lists below stand for it),
  # filled in by perception_node, its --help and the README table. Give either camera_pose or
  # camera_position + camera_orientation. With a full ROS install (tf2_ros importable) the pose
  # comes from tf instead (camera_pose_source, below; see the README, "Use it with your robot").
  camera_pose_source:
    type: string
    default_value: auto
    unit: ""
    description: "Where the camera pose comes from: 'tf' = the transform world_frame -> camera_frame from tf2_ros (/tf_static, e.g. static_transform_publisher or robot_state_publisher; frames are dropped until it is there; refused where tf2_ros is not importable); 'parameters' = camera_pose or camera_position + camera_orientation (default the simulator's camera); 'auto' = 'tf' where tf2_ros is importable (a full ROS 2 install), else 'parameters' (this package's pip install)."
    validation:
      one_of<>: [[auto, tf, parameters]]
    read_only: true
  camera_pose:
    type: double_array
    default_value: []
    unit: m, rad
    description: "Camera pose as a static transform world_frame -> camera_frame: 7 values x y z qx qy qz qw (static_transform_publisher's order) or 6 values x y z roll pitch yaw (radians, fixed axes as in URDF rpy); empty = camera_position and camera_orientation; not together with them."
    validation:
      size_lt<>: [8]
      element_bounds<>: [-100.0, 100.0]
  camera_position:
    type: double_array
    default_value: []
    unit: m
    description: "Camera optical frame position in world_frame (x, y, z); default the simulator's camera (config/sim.yaml cameras[0]). Not together with camera_pose."
    validation:
      size_lt<>: [4]
      element_bounds<>: [-100.0, 100.0]
  camera_orientation:
    type: double_array
    default_value: []
    unit: "1"
    description: "Camera optical frame orientation in world_frame, unit quaternion (x, y, z, w; norm 1 within 0.01, then normalised); default the simulator's camera. Not together with camera_pose."
    validation:
      size_lt<>: [5]
      element_bounds<>: [-1.0, 1.0]
  camera_frame:
    type: string
    default_value: ""
    unit: ""
    description: "The camera's optical frame id (child of the camera pose); depth images in another frame get one warning and are processed with this pose. Empty in the file = the simulator camera's frame_id (config/sim.yaml cameras[0])."
  urdf_path:
    type: string
    default_value: ""
    unit: ""
    description: "Arm URDF for the self-filter; empty = the package arm (urdf/mvee_arm.urdf)."
    read_only: true
  segment_radii:
    type: double_array
    default_value: []
    unit: m
    description: "Capsule radius of each arm skeleton segment for the self-filter and the distances (arm_info lists them), overriding the URDF's: one value per segment, 0 = keep the URDF's (its cylinder/sphere collision radius, or the radius that encloses its collision meshes). Empty = all from the URDF. Give the same values to perception_node and controller_node."
    validation:
      element_bounds<>: [0.0, 1.0]
    read_only: true
  world_frame:
    type: string
    default_value: base_link
    unit: ""
    description: "The robot base frame (REP 105 base_link; the parent of the camera pose): every output is in it and stamped with it."
  self_filter:
    type: bool
    default_value: true
    unit: ""
    description: "Remove the arm from the depth image (needs joint_states); false with no robot in view."
  background_file:
    type: string
    default_value: ""
    unit: ""
    description: "Background depth .npz to load; empty = learn it from the first background_frames frames."
  publish_debug_image:
    type: bool
    default_value: false
    unit: ""
    description: "Publish mvee/debug_image (obstacle masks and skeletons, rgb8)."
  image_reliability:
    type: string
    default_value: best_effort
    unit: ""
    description: "QoS of the image subscription: best_effort (matches any camera driver) or reliable (loses no frame of a reliable publisher such as sim_node; does not match a best-effort one)."
    read_only: true
    validation:
      one_of<>: [[best_effort, reliable]]
  camera_rate:
    type: double
    default_value: 0.0
    unit: Hz
    description: "The camera frame rate, to count frames lost before they reached the node (gaps in the image stamps); 0 = estimate it from the stamps."
    validation:
      bounds<>: [0.0, 1000.0]
  startup_wait_timeout:
    type: double
    default_value: 10.0
    unit: s
    description: "Depth images wait for the first camera_info and, with the self-filter, the first joint state (an ordinary start-up race, counted as dropped frames); a warning is logged when one has not come this long after the first image."
    validation:
      gt<>: [0.0]
perception:
  # --- segmentation (METHOD.md section 2) -----------------------------------------------
  min_depth:
    type: double
    default_value: 0.5
    unit: m
    description: "Readings nearer than this are no reading (sensor minimum range)."
    validation:
      bounds<>: [0.0, 20.0]
  max_depth:
    type: double
    default_value: 4.5
    unit: m
    description: "Readings farther than this are no reading (sensor maximum range). Must exceed min_depth."
    validation:
      bounds<>: [0.01, 20.0]
  workspace_min:
    type: double_array
    default_value: [-2.0, -2.0, -0.7]
    unit: m
    description: "Lower corner (x, y, z) of the world-frame workspace box (the arm's base frame); points outside it are ignored. z just above the floor keeps the floor out; the default fits the simulated world (floor at z = -0.75 m, the arm's base at 0)."
    validation:
      fixed_size<>: [3]
      element_bounds<>: [-100.0, 100.0]
  workspace_max:
    type: double_array
    default_value: [2.0, 2.0, 2.2]
    unit: m
    description: "Upper corner (x, y, z) of the world-frame workspace box; every element must exceed workspace_min's."
    validation:
      fixed_size<>: [3]
      element_bounds<>: [-100.0, 100.0]
  background_frames:
    type: int
    default_value: 10
    unit: frames
    description: "Frames whose per-pixel median becomes the background depth. 0 = no background model (every valid pixel in the workspace box is foreground) unless one is loaded from a file."
    validation:
      bounds<>: [0, 1000]
  background_margin:
    type: double
    default_value: 0.05
    unit: m
    description: "delta_bg, a pixel is foreground when its depth is below the background depth minus this."
    validation:
      bounds<>: [0.0, 2.0]
  self_filter_margin:
    type: double
    default_value: 0.015
    unit: m
    description: "delta_self, readings within a robot capsule's radius plus this are the robot and dropped (covers calibration and kinematic error; the sensor's depth noise is covered along the ray by self_filter_depth_tolerance instead, so a hand next to a link keeps its pixels)."
    validation:
      bounds<>: [0.0, 1.0]
  self_filter_depth_tolerance:
    type: double
    default_value: 0.03
    unit: m
    description: "delta_depth, a reading is also the robot when its ray within this of the reading meets a robot capsule (radius r_i), so the arm's own noisy surface is removed while a hand more than this in front of the arm is kept. 0 = the 3-D margin alone."
    validation:
      bounds<>: [0.0, 1.0]
  keep_out:
    type: bool
    default_value: true
    unit: '1'
    description: "Inside the arm's reach (a sphere about its shoulder of its reach + thickest link + keep_out_margin, above keep_out_min_z) no reading is background, so whatever was there while the background was learned (a person standing still, an object behind the start pose) is still seen. Needs the arm's model (perception_node has it)."
  keep_out_margin:
    type: double
    default_value: 0.5
    unit: m
    description: "How far beyond the arm's reach the keep-out zone extends; at least the controller's safety_index plus what an approaching person is felt earlier (approach_horizon x speed)."
    validation:
      bounds<>: [0.0, 10.0]
  keep_out_min_z:
    type: double
    default_value: 0.03
    unit: m
    description: "The keep-out zone starts this high in the arm's base frame (above the mounting plane, so the pedestal or table top the arm stands on stays background)."
    validation:
      bounds<>: [-100.0, 100.0]
  occlusion_fill:
    type: double
    default_value: 0.45
    unit: m
    description: "Where the arm (with occlusion_fill_obstacles, also a nearer obstacle) hides part of an obstacle from the camera (nearer to it than the obstacle beside it in the image), the obstacle is assumed to continue behind it up to this far (a forearm with its hand), at the nearest depth that reach allows; that hidden part gets capsules of its own at a quarter of the resolution, marked assumed (the controller takes distances from them, directions from what is seen). 0 = only what is seen."
    validation:
      bounds<>: [0.0, 2.0]
  occlusion_fill_obstacles:
    type: bool
    default_value: true
    unit: '1'
    description: "Fill behind other obstacles too: where an obstacle nearer to the camera hides part of one beside it (a hand reaching behind another person), the hidden part is filled in as behind the arm (never in front of the nearer obstacle's seen surface), where it could come within occlusion_fill_range of the arm."
  occlusion_fill_range:
    type: double
    default_value: 0.5
    unit: m
    description: "Pixels other than the arm's join an obstacle's hidden part only where their ray passes within this distance of the arm's surface: farther, what they may hide cannot come near the arm. Keeps the fill (and the perception time) to the arm's surroundings in a crowd. At least the distance at which obstacles start to matter to the controller (safety_index, ssm_slow_distance)."
    validation:
      bounds<>: [0.01, 5.0]
  opening_kernel:
    type: int
    default_value: 3
    unit: px
    description: "Side of the square structuring element of the morphological opening; 0 or 1 switches the opening off."
    validation:
      bounds<>: [0, 31]
  min_component_area:
    type: int
    default_value: 200
    unit: px
    description: "A_min, connected components with fewer pixels are dropped as noise."
    validation:
      bounds<>: [1, 10000000]
  max_obstacles:
    type: int
    default_value: 10
    unit: '1'
    description: "Only the largest this many components become obstacles."
    validation:
      bounds<>: [1, 1000]
  depth_edge_threshold:
    type: double
    default_value: 0.03
    unit: '1'
    description: "A pixel with an 8-neighbour nearer by more than this fraction of its own depth lies just behind a depth edge and is dropped, so that objects at different depths which touch in the image become separate components, and flying pixels between them go. The nearer side keeps its full silhouette. 0 switches it off."
    validation:
      bounds<>: [0.0, 10.0]
  occlusion_margin:
    type: int
    default_value: 24
    unit: px
    description: "Margin around each obstacle's bounding box within which robot pixels and other obstacles nearer than it count as possibly hiding part of it, so that an occluder (the arm passing in front of a person) does not make it thinner; bounds the width such an occlusion can restore."
    validation:
      bounds<>: [1, 200]
  # --- skeleton (METHOD.md sections 3-4) ------------------------------------------------
  douglas_peucker_tolerance:
    type: double
    default_value: 3.0
    unit: px
    description: "Tolerance of the Douglas-Peucker simplification of each skeleton branch, applied to (row, col, half-width) so that a polyline segment also ends where the width changes by more than this."
    validation:
      bounds<>: [0.0, 1000.0]
  spur_ratio:
    type: double
    default_value: 1.0
    unit: '1'
    description: "A branch from a junction to an endpoint shorter than this times the mask's half-width at the junction is a boundary artefact and pruned (one pass). 0 keeps every branch."
    validation:
      bounds<>: [0.0, 100.0]
  extend_branch_ends:
    type: bool
    default_value: true
    unit: '1'
    description: "Continue each branch from its free end to where the limb's end sphere lies (thinning stops short of the tips of hands, feet and head); see core/perception/skeleton.extend_branch_ends."
  depth_window:
    type: int
    default_value: 2
    unit: px
    description: "Half-size of the window around a skeleton pixel whose median mask depth is d_s (window side 2*depth_window + 1)."
    validation:
      bounds<>: [0, 20]
  radius_model:
    type: string
    default_value: silhouette
    unit: '1'
    description: "How r_s follows from the half-width w_s and depth d_s. paper = w_s d_s / f (METHOD.md section 4); silhouette = the exact tangent-cone relation for a round limb, d_s tau / (sqrt(1 + tau^2) - tau) with tau = w_s / f, about (1 + tau) times larger (see core/perception/skeleton.lift_skeleton)."
    validation:
      one_of<>: [[silhouette, paper]]
  axis_model:
    type: string
    default_value: depth
    unit: '1'
    description: "Where the axis point of skeleton pixel s goes. depth = s back-projected at depth d_s + r_s (METHOD.md section 4); oblique = the surface point moved r_s / sin(beta) along the ray, beta the angle between the ray and the limb (from the chain's surface points), which is where the ray meets the axis of a round limb seen at an angle (see core/perception/skeleton.lift_skeleton)."
    validation:
      one_of<>: [[oblique, depth]]
  # --- primitives (METHOD.md section 4) -------------------------------------------------
  radius_inflation:
    type: double
    default_value: 0.0
    unit: m
    description: "Safety inflation added to every capsule radius and to every half-extent of the bounding boxes."
    validation:
      bounds<>: [0.0, 1.0]
  fit_capsule_axes:
    type: bool
    default_value: true
    unit: '1'
    description: "Each capsule's axis is the least-squares line through the lifted skeleton points of its polyline segment (between their extreme projections) instead of the segment between its two vertex points, whose depth may be off (bends, junctions); the radius still covers every skeleton sphere of the segment (see core/perception/primitives.chain_capsules)."
  capsule_radius_spread:
    type: double
    default_value: 0.01
    unit: m
    description: "A polyline segment whose skeleton radii r_s spread (max - min) by more than the larger of this and capsule_radius_spread_ratio times the smallest is split in two (recursively), since its capsule takes the largest r_s along it (e.g. the wide elbow bend at the end of a forearm). 1.0 effectively switches splitting off (see core/perception/primitives.split_spans_by_radius)."
    validation:
      bounds<>: [0.0, 1.0]
  capsule_radius_spread_ratio:
    type: double
    default_value: 0.3
    unit: '1'
    description: "Radius spread tolerated within one capsule in units of its smallest skeleton radius (so thick parts such as the torso are not cut into many short capsules); see capsule_radius_spread."
    validation:
      bounds<>: [0.0, 10.0]
  capsule_min_span:
    type: int
    default_value: 8
    unit: px
    description: "Fewest skeleton pixels (chain steps) on either side of a split made by capsule_radius_spread, so that pixel noise in the half-widths does not cut a limb into tiny capsules."
    validation:
      bounds<>: [1, 10000]
  emit_bounding_boxes:
    type: bool
    default_value: true
    unit: '1'
    description: "Add each obstacle's superquadric bounding box (cuboid) to the primitive set after its capsules."
  occlusion_depth:
    type: double
    default_value: 0.5
    unit: m
    description: "How far behind what the camera sees of an obstacle it may extend unseen; each capsule gets up to 4 capsule rungs extruded away from the camera (core/perception/occlusion.py), so a person whose back faces the camera is taken to occupy the space in front of them where their hands may be. 0 = only what is seen."
    validation:
      bounds<>: [0.0, 5.0]
  bounding_box_margin:
    type: double
    default_value: 0.03
    unit: m
    description: "A bounding box counts no nearer to a robot segment than its obstacle's nearest capsule minus this (it stands for the box intersected with the capsules grown by this), so a whole-person box that overlaps the links a person reaches towards neither hides the hand's approach nor sets the direction of the push; it still adds up to this much margin where the capsules leave gaps."
    validation:
      bounds<>: [0.0, 10.0]
  # --- tracking (obstacle velocity) ------------------------------------------------------
  track_gate:
    type: double
    default_value: 0.5
    unit: m
    description: "An obstacle is the same as one of the previous frame when their 3-D centroids are closer than this."
    validation:
      bounds<>: [0.0, 100.0]
  velocity_smoothing:
    type: double
    default_value: 0.5
    unit: '1'
    description: "Weight of the newest finite difference in the exponentially filtered velocity (1 = raw finite difference)."
    validation:
      bounds<>: [0.0, 1.0]
  track_max_gap:
    type: double
    default_value: 0.5
    unit: s
    description: "A track unseen for longer than this is dropped, so an obstacle seen again after such a gap is a new track (new id) whose velocity restarts at zero."
    validation:
      bounds<>: [0.0, 3600.0]
  # --- joint state for the self-filter -------------------------------------------------
  joint_history_size:
    type: int
    default_value: 200
    unit: '1'
    description: "Joint states kept to find the one nearest an image stamp."
    validation:
      bounds<>: [1, 100000]
  joint_state_tolerance:
    type: double
    default_value: 0.05
    unit: s
    description: "The joint state nearest the image stamp must be at most this far from it, else the frame is not self-filtered with it (stale)."
    validation:
      bounds<>: [0.0, 60.0]
