# Perception parameters (METHOD.md sections 1-4): every threshold of the depth -> primitives
# pipeline, with its default, unit, meaning and valid range.
#
# Format (one entry per parameter, in the spirit of generate_parameter_library):
#   name:
#     type: double | int | bool | double_array | string
#     default: the value used when nothing overrides it
#     unit: m, s, px, 1 (dimensionless) or frames
#     range: [low, high], inclusive; for arrays it bounds every element (not for strings)
#     choices: the allowed values (string only)
#     length: number of elements (double_array only)
#     description: what it does
# Loaded by mvee_avoidance.core.perception_parameters.PerceptionParameters.from_yaml(); a file
# holding plain `name: value` pairs (optionally under `<node>: ros__parameters:`) overrides
# these defaults instead.
perception:
  # --- segmentation (METHOD.md section 2) -----------------------------------------------
  min_depth:
    type: double
    default: 0.5
    unit: m
    range: [0.0, 20.0]
    description: Readings nearer than this are no reading (sensor minimum range).
  max_depth:
    type: double
    default: 4.5
    unit: m
    range: [0.01, 20.0]
    description: Readings farther than this are no reading (sensor maximum range). Must exceed min_depth.
  workspace_min:
    type: double_array
    length: 3
    default: [-2.0, -2.0, -0.7]
    unit: m
    range: [-100.0, 100.0]
    description: Lower corner (x, y, z) of the world-frame workspace box (the arm's base frame); points outside it are ignored. z just above the floor keeps the floor out; the default fits the simulated world (floor at z = -0.75 m, the arm's base at 0).
  workspace_max:
    type: double_array
    length: 3
    default: [2.0, 2.0, 2.2]
    unit: m
    range: [-100.0, 100.0]
    description: Upper corner (x, y, z) of the world-frame workspace box; every element must exceed workspace_min's.
  background_frames:
    type: int
    default: 10
    unit: frames
    range: [0, 1000]
    description: Frames whose per-pixel median becomes the background depth. 0 = no background model (every valid pixel in the workspace box is foreground) unless one is loaded from a file.
  background_margin:
    type: double
    default: 0.05
    unit: m
    range: [0.0, 2.0]
    description: delta_bg, a pixel is foreground when its depth is below the background depth minus this.
  self_filter_margin:
    type: double
    default: 0.015
    unit: m
    range: [0.0, 1.0]
    description: delta_self, readings within a robot capsule's radius plus this are the robot and dropped (covers calibration and kinematic error; the sensor's depth noise is covered along the ray by self_filter_depth_tolerance instead, so a hand next to a link keeps its pixels).
  self_filter_depth_tolerance:
    type: double
    default: 0.03
    unit: m
    range: [0.0, 1.0]
    description: delta_depth, a reading is also the robot when its ray within this of the reading meets a robot capsule (radius r_i), so the arm's own noisy surface is removed while a hand more than this in front of the arm is kept. 0 = the 3-D margin alone.
  keep_out:
    type: bool
    default: true
    unit: '1'
    range: [0, 1]
    description: Inside the arm's reach (a sphere about its shoulder of its reach + thickest link + keep_out_margin, above keep_out_min_z) no reading is background, so whatever was there while the background was learned (a person standing still, an object behind the start pose) is still seen. Needs the arm's model (perception_node has it).
  keep_out_margin:
    type: double
    default: 0.5
    unit: m
    range: [0.0, 10.0]
    description: How far beyond the arm's reach the keep-out zone extends; at least the controller's safety_index plus what an approaching person is felt earlier (approach_horizon x speed).
  keep_out_min_z:
    type: double
    default: 0.03
    unit: m
    range: [-100.0, 100.0]
    description: The keep-out zone starts this high in the arm's base frame (above the mounting plane, so the pedestal or table top the arm stands on stays background).
  occlusion_fill:
    type: double
    default: 0.15
    unit: m
    range: [0.0, 2.0]
    description: Where the arm hides part of an obstacle from the camera (nearer to it than the obstacle beside it in the image), the obstacle is assumed to continue behind the arm up to this far, bending towards the arm at up to 45 degrees. 0 = only what is seen.
  opening_kernel:
    type: int
    default: 3
    unit: px
    range: [0, 31]
    description: Side of the square structuring element of the morphological opening; 0 or 1 switches the opening off.
  min_component_area:
    type: int
    default: 200
    unit: px
    range: [1, 10000000]
    description: A_min, connected components with fewer pixels are dropped as noise.
  max_obstacles:
    type: int
    default: 10
    unit: '1'
    range: [1, 1000]
    description: Only the largest this many components become obstacles.
  depth_edge_threshold:
    type: double
    default: 0.03
    unit: '1'
    range: [0.0, 10.0]
    description: A pixel with an 8-neighbour nearer by more than this fraction of its own depth lies just behind a depth edge and is dropped, so that objects at different depths which touch in the image become separate components, and flying pixels between them go. The nearer side keeps its full silhouette. 0 switches it off.
  occlusion_margin:
    type: int
    default: 24
    unit: px
    range: [1, 200]
    description: Margin around each obstacle's bounding box within which robot pixels and other obstacles nearer than it count as possibly hiding part of it, so that an occluder (the arm passing in front of a person) does not make it thinner; bounds the width such an occlusion can restore.
  # --- skeleton (METHOD.md sections 3-4) ------------------------------------------------
  douglas_peucker_tolerance:
    type: double
    default: 3.0
    unit: px
    range: [0.0, 1000.0]
    description: Tolerance of the Douglas-Peucker simplification of each skeleton branch, applied to (row, col, half-width) so that a polyline segment also ends where the width changes by more than this.
  spur_ratio:
    type: double
    default: 1.0
    unit: '1'
    range: [0.0, 100.0]
    description: A branch from a junction to an endpoint shorter than this times the mask's half-width at the junction is a boundary artefact and pruned (one pass). 0 keeps every branch.
  extend_branch_ends:
    type: bool
    default: true
    unit: '1'
    range: [0, 1]
    description: Continue each branch from its free end to where the limb's end sphere lies (thinning stops short of the tips of hands, feet and head); see core/skeleton.extend_branch_ends.
  depth_window:
    type: int
    default: 2
    unit: px
    range: [0, 20]
    description: Half-size of the window around a skeleton pixel whose median mask depth is d_s (window side 2*depth_window + 1).
  radius_model:
    type: string
    default: silhouette
    unit: '1'
    choices: [silhouette, paper]
    description: How r_s follows from the half-width w_s and depth d_s. paper = w_s d_s / f (METHOD.md section 4); silhouette = the exact tangent-cone relation for a round limb, d_s tau / (sqrt(1 + tau^2) - tau) with tau = w_s / f, about (1 + tau) times larger (see core/skeleton.lift_skeleton).
  axis_model:
    type: string
    default: depth
    unit: '1'
    choices: [oblique, depth]
    description: Where the axis point of skeleton pixel s goes. depth = s back-projected at depth d_s + r_s (METHOD.md section 4); oblique = the surface point moved r_s / sin(beta) along the ray, beta the angle between the ray and the limb (from the chain's surface points), which is where the ray meets the axis of a round limb seen at an angle (see core/skeleton.lift_skeleton).
  # --- primitives (METHOD.md section 4) -------------------------------------------------
  radius_inflation:
    type: double
    default: 0.0
    unit: m
    range: [0.0, 1.0]
    description: Safety inflation added to every capsule radius and to every half-extent of the bounding boxes.
  fit_capsule_axes:
    type: bool
    default: true
    unit: '1'
    range: [0, 1]
    description: Each capsule's axis is the least-squares line through the lifted skeleton points of its polyline segment (between their extreme projections) instead of the segment between its two vertex points, whose depth may be off (bends, junctions); the radius still covers every skeleton sphere of the segment (see core/primitives.chain_capsules).
  capsule_radius_spread:
    type: double
    default: 0.01
    unit: m
    range: [0.0, 1.0]
    description: A polyline segment whose skeleton radii r_s spread (max - min) by more than the larger of this and capsule_radius_spread_ratio times the smallest is split in two (recursively), since its capsule takes the largest r_s along it (e.g. the wide elbow bend at the end of a forearm). 1.0 effectively switches splitting off (see core/primitives.split_spans_by_radius).
  capsule_radius_spread_ratio:
    type: double
    default: 0.3
    unit: '1'
    range: [0.0, 10.0]
    description: Radius spread tolerated within one capsule in units of its smallest skeleton radius (so thick parts such as the torso are not cut into many short capsules); see capsule_radius_spread.
  capsule_min_span:
    type: int
    default: 8
    unit: px
    range: [1, 10000]
    description: Fewest skeleton pixels (chain steps) on either side of a split made by capsule_radius_spread, so that pixel noise in the half-widths does not cut a limb into tiny capsules.
  emit_bounding_boxes:
    type: bool
    default: true
    unit: '1'
    range: [0, 1]
    description: Add each obstacle's superquadric bounding box (cuboid) to the primitive set after its capsules.
  occlusion_depth:
    type: double
    default: 0.5
    unit: m
    range: [0.0, 5.0]
    description: How far behind what the camera sees of an obstacle it may extend unseen; each capsule gets up to 4 capsule rungs extruded away from the camera (core/occlusion.py), so a person whose back faces the camera is taken to occupy the space in front of them where their hands may be. 0 = only what is seen.
  bounding_box_margin:
    type: double
    default: 0.03
    unit: m
    range: [0.0, 10.0]
    description: A bounding box counts no nearer to a robot segment than its obstacle's nearest capsule minus this (it stands for the box intersected with the capsules grown by this), so a whole-person box that overlaps the links a person reaches towards neither hides the hand's approach nor sets the direction of the push; it still adds up to this much margin where the capsules leave gaps.
  # --- tracking (obstacle velocity) ------------------------------------------------------
  track_gate:
    type: double
    default: 0.5
    unit: m
    range: [0.0, 100.0]
    description: An obstacle is the same as one of the previous frame when their 3-D centroids are closer than this.
  velocity_smoothing:
    type: double
    default: 0.5
    unit: '1'
    range: [0.0, 1.0]
    description: Weight of the newest finite difference in the exponentially filtered velocity (1 = raw finite difference).
  track_max_gap:
    type: double
    default: 0.5
    unit: s
    range: [0.0, 3600.0]
    description: A track unseen for longer than this is dropped, so an obstacle seen again after such a gap is a new track (new id) whose velocity restarts at zero.
  # --- joint state for the self-filter -------------------------------------------------
  joint_history_size:
    type: int
    default: 200
    unit: '1'
    range: [1, 100000]
    description: Joint states kept to find the one nearest an image stamp.
  joint_state_tolerance:
    type: double
    default: 0.05
    unit: s
    range: [0.0, 60.0]
    description: The joint state nearest the image stamp must be at most this far from it, else the frame is not self-filtered with it (stale).
