# Parameters of the reactive controller: the MVEE control law (mvee_avoidance/core/control/mvee.py),
# the single-point APF baseline (core/control/apf.py), speed and separation monitoring (core/control/safety.py)
# (namespace `mvee_controller`) and controller_node's own parameters (namespace `controller_node`).
#
# The schema vocabulary of generate_parameter_library, shared by every config/*.yaml schema
# (controller.yaml, perception.yaml, sim_node.yaml) and read by one loader and rule engine,
# mvee_avoidance.core.parameter_schema: every parameter has a type, a default_value, a unit, a
# description and validation rules (gt<>, gt_eq<>, lt_eq<>, bounds<> inclusive, one_of<>,
# fixed_size<>, element_bounds<>) and, for what is only read at start-up, read_only: true.
# controller_node declares its ROS parameters from this file
# (descriptions, units and ranges in `ros2 param describe`, `controller_node --help`);
# mvee_avoidance.core.control.parameters.ControllerParameters holds the same defaults and rules
# for the control law (test/test_mvee.py keeps the two identical). Symbols refer to METHOD.md
# section 7. Units: m, s, rad; forces are virtual newtons (N), torques N m.
#
# A ROS 2 parameter file overriding some of them:
#   controller_node:
#     ros__parameters:
#       safety_index: 0.3
mvee_controller:
  method:
    type: string
    default_value: mvee
    unit: ""
    description: "Control law: mvee (every threatened segment pushed away), apf (classic single-point potential field at the tool, the baseline), or attraction_only (no avoidance at all, to show what the avoidance prevents; switch ssm_enabled off too for contact)."
    validation:
      one_of<>: [[mvee, apf, attraction_only]]
  control_rate:
    type: double
    default_value: 500.0
    unit: Hz
    description: "Rate of the control loop; the step's joint velocity limit is qdot_max * dt with dt = 1 / control_rate."
    validation:
      gt<>: [0.0]

  # --- repulsion (MVEE) ---------------------------------------------------------------------
  safety_index:
    type: double
    default_value: 0.25
    unit: m
    description: "Safety index rho: influence distance of an obstacle; the repulsion is zero at (effective) clearances >= rho and half its maximum at rho / 2."
    validation:
      gt<>: [0.0]
  repulsion_max:
    type: double
    default_value: 60.0
    unit: N
    description: "F_max in f(d) = F_max / (1 + exp((2 d / rho - 1) alpha)): the repulsive magnitude at contact. Keep it well above attraction_max so that the repulsion wins near an obstacle (it also caps the APF baseline's repulsion)."
    validation:
      gt_eq<>: [0.0]
  repulsion_steepness:
    type: double
    default_value: 6.0
    unit: "1"
    description: "alpha in f(d): how sharply the repulsion rises from 0 at rho to F_max at contact."
    validation:
      bounds<>: [0.1, 50.0]
  tangential_gain:
    type: double
    default_value: 1.0
    unit: "1"
    description: "k_t: tangential part of each control point's force relative to its radial part (F_t = k_t f t); lets the arm slide round an obstacle instead of stalling where attraction and repulsion cancel."
    validation:
      gt_eq<>: [0.0]
  tangential_bias:
    type: double
    default_value: 0.05
    unit: "1"
    description: "beta: weight of the fixed perpendicular b (n x z, or n x x for a vertical n) blended into the projected goal direction, t = (P g + beta |g| b) / max(|.|, smoothing |g|); breaks exactly symmetric cases. 0 = the fallback only where the projection is exactly zero."
    validation:
      bounds<>: [0.0, 1.0]
  tangential_smoothing:
    type: double
    default_value: 0.25
    unit: "1"
    description: "The tangential direction is normalised by max(|v|, smoothing |x_g - x_e|) instead of |v|, so it shrinks continuously instead of flipping where the goal direction is parallel to the normal (0 = plain unit vector)."
    validation:
      bounds<>: [0.0, 1.0]
  reaction_damping:
    type: double
    default_value: 0.3
    unit: N s/m
    description: "D in F_react = F_R - D J_F qdot (the paper's one tuning parameter). The torque iteration stays stable while step_gain * D * |J_F|^2 / dt is well below 1."
    validation:
      gt_eq<>: [0.0]

  weight_mobility_reference:
    type: double
    default_value: 0.1
    unit: m/rad
    description: "Mobility gate of the priority weights: W_i^l is proportional to |F_i^l| min(1, |J_i[l, :]| / this), so a control point on or next to a joint axis (the column on its pedestal, the root of a link), which the joints cannot move along l, does not take the weight from the segments that can move away. 0 = METHOD.md's force-only weights."
    validation:
      gt_eq<>: [0.0]

  # --- moving obstacles ---------------------------------------------------------------------
  prediction_max_age:
    type: double
    default_value: 0.1
    unit: s
    description: "Each primitive is moved to the control time by its velocity times the age of the obstacle data, at most this age (older data is extrapolated no further)."
    validation:
      gt_eq<>: [0.0]
  approach_horizon:
    type: double
    default_value: 0.3
    unit: s
    description: "T_h: the repulsion uses d_eff = d - T_h * clip(v, -recede_speed_max, approach_speed_max), v = obstacle velocity along the normal towards the link, so an approaching obstacle pushes harder and from further away, a receding one softer. 0 = ignore obstacle velocities in the repulsion."
    validation:
      gt_eq<>: [0.0]
  approach_speed_max:
    type: double
    default_value: 2.0
    unit: m/s
    description: "Largest approach speed counted in d_eff (people's hands reach about 2 m/s); bounds the velocity term."
    validation:
      gt_eq<>: [0.0]
  recede_speed_max:
    type: double
    default_value: 0.25
    unit: m/s
    description: "Largest receding speed counted in d_eff; smaller than approach_speed_max so that a close, receding obstacle still repels."
    validation:
      gt_eq<>: [0.0]

  approach_frames:
    type: int
    default_value: 4
    unit: frames
    description: "Obstacle frames over which each segment's approach speed (how fast its clearance shrinks through the obstacles' own motion) is fitted by least squares; more frames, less noise, more lag."
    validation:
      bounds<>: [2, 30]

  # --- task ---------------------------------------------------------------------------------
  attraction_gain:
    type: double
    default_value: 400.0
    unit: N/m
    description: "k_a in the task force F_a = sat(k_a (x_g - x_e), F_a,max) - k_v xdot_e."
    validation:
      gt_eq<>: [0.0]
  attraction_max:
    type: double
    default_value: 20.0
    unit: N
    description: "F_a,max: saturation of the attraction (reached at attraction_max / attraction_gain from the goal)."
    validation:
      gt<>: [0.0]
  task_damping:
    type: double
    default_value: 0.2
    unit: N s/m
    description: "k_v: damping of the tool velocity in the task force."
    validation:
      gt_eq<>: [0.0]
  posture_gain:
    type: double
    default_value: 2.0
    unit: N m/rad
    description: "k_p of the null-space posture term k_p (I - J_e^+ J_e)(posture - q); it also takes the arm out of the singular stretched zero pose, where J_e^T F_a vanishes. 0 = off."
    validation:
      gt_eq<>: [0.0]
  posture:
    type: double_array
    default_value: [0.0, 0.0, 0.0, 0.6, 0.0, 0.0, 0.0]
    unit: rad
    description: "Preferred joint positions for the posture term (one per joint, inside the joint limits); the default bends the elbow of the default arm."
    validation:
      fixed_size<>: [7]
  posture_damping:
    type: double
    default_value: 0.01
    unit: m
    description: "lambda of the damped pseudo-inverse J_e^+ = J_e^T (J_e J_e^T + lambda^2 I)^-1 in the posture projector."
    validation:
      gt<>: [0.0]

  # --- torque iteration ---------------------------------------------------------------------
  step_gain:
    type: double
    default_value: 0.001
    unit: rad/(N m)
    description: "eta in q_(k+1) = q_k + eta tau_k (per control step)."
    validation:
      gt<>: [0.0]
  velocity_limit_scale:
    type: double
    default_value: 1.0
    unit: "1"
    description: "Fraction of each joint's URDF velocity limit a step may use: |dq_j| <= scale * qdot_max_j * dt (the whole step is scaled, keeping its direction)."
    validation:
      gt<>: [0.0]
      lt_eq<>: [1.0]
  joint_limit_margin:
    type: double
    default_value: 0.01
    unit: rad
    description: "Commands stay this far inside each joint's position limits."
    validation:
      gt_eq<>: [0.0]
  goal_tolerance:
    type: double
    default_value: 0.01
    unit: m
    description: "eps_goal: the goal is reached when |x_e - x_g| <= goal_tolerance and the arm is still; the tangential force also fades out within this distance of the goal."
    validation:
      gt<>: [0.0]
  still_velocity:
    type: double
    default_value: 0.05
    unit: rad/s
    description: "The arm counts as still when every |qdot_j| <= still_velocity."
    validation:
      gt<>: [0.0]

  # --- speed and separation monitoring ------------------------------------------------------
  ssm_enabled:
    type: bool
    default_value: true
    unit: ""
    description: "Speed and separation monitoring: scale the goal-directed motion down between ssm_slow_distance and ssm_stop_distance and hold position below ssm_stop_distance."
  ssm_slow_distance:
    type: double
    default_value: 0.15
    unit: m
    description: "d_slow: below this minimum clearance the task and posture torques are scaled by (d_min - d_stop) / (d_slow - d_stop)."
    validation:
      gt<>: [0.0]
  ssm_stop_distance:
    type: double
    default_value: 0.03
    unit: m
    description: "d_stop: protective distance; below it the arm holds position (protective stop). Must be smaller than ssm_slow_distance."
    validation:
      gt_eq<>: [0.0]
  ssm_hysteresis:
    type: double
    default_value: 0.02
    unit: m
    description: "A protective stop ends only when the minimum clearance exceeds ssm_stop_distance + ssm_hysteresis (the release distance). While it lasts, in evade mode, the links inside the release distance are the threatened ones: none may come nearer to an obstacle, the others not nearer than the release distance."
    validation:
      gt_eq<>: [0.0]
  ssm_stop_mode:
    type: string
    default_value: evade
    unit: ""
    description: "What a protective stop does: evade (default) stops all goal-directed motion but still lets the reaction force move the threatened links away, so a person who keeps approaching a stopped arm is not run into by their own motion; hold freezes the arm exactly (q_next = q), the ISO/TS 15066 protective stop of a fixed machine."
    validation:
      one_of<>: [[evade, hold]]

  ssm_stop_dwell:
    type: double
    default_value: 0.5
    unit: s
    description: "Minimum length of a protective stop: once started it lasts at least this long, whatever the clearance does meanwhile, so sensor noise around ssm_stop_distance cannot make the arm stop and go in quick succession."
    validation:
      gt_eq<>: [0.0]

  ssm_min_mobility:
    type: double
    default_value: 0.02
    unit: m/rad
    description: "Speed and separation monitoring looks only at segments whose control point the joints can move at least this fast per rad/s (Jacobian norm): the column turning on its own axis and the shoulder sphere cannot come at anyone, so a person standing at the pedestal does not stop the task (the parts that can move still slow and stop by their own clearance). 0 counts every segment."
    validation:
      gt_eq<>: [0.0]

  # --- APF baseline -------------------------------------------------------------------------
  apf_repulsion_gain:
    type: double
    default_value: 0.1
    unit: N m^3
    description: "eta_r of the APF baseline's repulsion at the tool, eta_r (1/d - 1/rho) / d^2 (Khatib's FIRAS), capped at repulsion_max."
    validation:
      gt_eq<>: [0.0]

  # --- node ---------------------------------------------------------------------------------
  input_timeout:
    type: double
    default_value: 0.1
    unit: s
    description: "The controller node holds position when the joint state or the obstacle stream is older than this, and resumes when fresh data returns."
    validation:
      gt<>: [0.0]

controller_node:
  urdf_path:
    type: string
    default_value: ""
    unit: ""
    description: "URDF of the arm; empty = the package arm (urdf/mvee_arm.urdf)."
    read_only: true
  segment_radii:
    type: double_array
    default_value: []
    unit: m
    description: "Capsule radius of each arm skeleton segment (arm_info lists them), overriding the URDF's: one value per segment, 0 = keep the URDF's (its cylinder/sphere collision radius, or the radius that encloses its collision meshes). Empty = all from the URDF. Give the same values to perception_node and controller_node."
    validation:
      element_bounds<>: [0.0, 1.0]
    read_only: true
  world_frame:
    type: string
    default_value: base_link
    unit: ""
    description: "The robot base frame (REP 105 base_link): goals must be given in it, obstacles are expected in it (others get one warning and are used as they are) and the outputs are stamped with it."
  goal:
    type: double_array
    default_value: [0.0, -0.65, 0.45]
    unit: m
    description: "Initial goal of the tool point (x, y, z) in the arm base frame; goal_pose replaces it."
    read_only: true
    validation:
      fixed_size<>: [3]
      element_bounds<>: [-10.0, 10.0]
  diagnostics_rate:
    type: double
    default_value: 100.0
    unit: Hz
    description: "Rate of mvee/segment_distances, mvee/control_points and mvee/reaction_force."
    validation:
      bounds<>: [1.0, 2000.0]
  resync_tolerance:
    type: double
    default_value: 0.05
    unit: rad
    description: "The command is re-synchronised to the measured joints when the two differ by more than this."
    validation:
      bounds<>: [0.0, 3.0]
  obstacle_source:
    type: string
    default_value: primitives
    unit: ""
    description: "primitives: read mvee/obstacle_primitives (compact PointCloud2, cheap at 500 Hz); markers: read mvee/obstacles (the MarkerArray, for a perception that only publishes it)."
    read_only: true
    validation:
      one_of<>: [[primitives, markers]]
  trajectory_topic:
    type: string
    default_value: ""
    unit: ""
    description: "Also send every command as trajectory_msgs/JointTrajectory on this topic, for a joint_trajectory_controller (e.g. /joint_trajectory_controller/joint_trajectory): one point, positions = the joint_commands positions, time_from_start = one control period, joint_names = the URDF chain's, header.stamp as trajectory_stamp says. Empty = off."
    read_only: true
  trajectory_stamp:
    type: string
    default_value: zero
    unit: ""
    description: "header.stamp of the JointTrajectory: zero (start on arrival, the default) or now (the control time on the node's clock). A joint_trajectory_controller drops a trajectory whose stamp + time_from_start has passed when it arrives (a delay above one control period, or another clock); zero avoids that."
    read_only: true
    validation:
      one_of<>: [[now, zero]]
  forward_command_topic:
    type: string
    default_value: ""
    unit: ""
    description: "Also send every command as std_msgs/Float64MultiArray (the joint_commands message itself) on this topic, for ros2_control's forward_position_controller (e.g. /forward_position_controller/commands). Empty = off."
    read_only: true
