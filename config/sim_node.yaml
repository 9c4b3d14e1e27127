# Parameters of sim_node (the ROS node around the pybullet world). The simulated world itself
# (physics, arm, cameras, people) is described in config/sim.yaml, which the `config_file`
# parameter merges a user file over.
#
# The schema vocabulary of generate_parameter_library, shared by every config/*.yaml schema
# (controller.yaml, perception.yaml, sim_node.yaml) and read by one loader and rule engine,
# mvee_avoidance.core.parameter_schema (type, default_value, unit, description, validation;
# read_only: true for what is only read at start-up).
# A ROS 2 parameter file overriding some of them:
#   sim_node:
#     ros__parameters:
#       scenario: walk
#       real_time_factor: 0.5
sim_node:
  config_file:
    type: string
    default_value: ""
    unit: ""
    description: "Simulation YAML merged over config/sim.yaml (only the keys that differ); empty = config/sim.yaml alone."
    read_only: true
  urdf_path:
    type: string
    default_value: ""
    unit: ""
    description: "URDF of the simulated 7-DOF arm, overriding the config's world.urdf; empty = the config's (the package arm by default)."
    read_only: true
  scenario:
    type: string
    default_value: ""
    unit: ""
    description: "paper | reach | walk | random, or a comma list of them (one person each); empty = the config's."
    read_only: true
  seed:
    type: int
    default_value: -1
    unit: ""
    description: "Seed of the random motions and of the camera noise; -1 = the config's."
    read_only: true
    validation:
      bounds<>: [-1, 2147483647]
  physics_rate:
    type: double
    default_value: 0.0
    unit: Hz
    description: "Physics step rate; 0 = the config's (240 Hz by default)."
    read_only: true
    validation:
      bounds<>: [0.0, 10000.0]
  real_time_factor:
    type: double
    default_value: 1.0
    unit: "1"
    description: "Simulation speed against the wall clock: 1 real time, 2 twice as fast, 0 as fast as possible (ignored in lock-step)."
    validation:
      bounds<>: [0.0, 100.0]
  lock_step:
    type: bool
    default_value: false
    unit: ""
    description: "Advance only after each joint command, and past a camera frame only once perception's obstacles for it arrived: the outcome does not depend on the machine's speed."
    read_only: true
  lock_step_period:
    type: double
    default_value: 0.002
    unit: s
    description: "Simulated time advanced per joint command in lock-step (the control period)."
    validation:
      bounds<>: [0.0001, 1.0]
  lock_step_timeout:
    type: double
    default_value: 1.0
    unit: s
    description: "Wall time after which lock-step advances anyway (with one log line), so a missing node slows the run down but never deadlocks it."
    validation:
      bounds<>: [0.0, 60.0]
  depth_encoding:
    type: string
    default_value: 16UC1
    unit: ""
    description: "Encoding of camera/depth/image_raw: 16UC1 (millimetres) or 32FC1 (metres)."
    validation:
      one_of<>: [[16UC1, 32FC1]]
  joint_state_rate:
    type: double
    default_value: 500.0
    unit: Hz
    description: "Rate of joint_states (at most the physics rate)."
    read_only: true
    validation:
      bounds<>: [1.0, 10000.0]
  publish_ground_truth:
    type: bool
    default_value: true
    unit: ""
    description: "Publish sim/ground_truth/clearance and sim/ground_truth/people (evaluation only; no node reads them)."
  ground_truth_rate:
    type: double
    default_value: 30.0
    unit: Hz
    description: "Rate of the ground-truth topics."
    read_only: true
    validation:
      bounds<>: [0.1, 1000.0]
  world_frame:
    type: string
    default_value: base_link
    unit: ""
    description: "The robot base frame (REP 105 base_link, the arm's base link in the simulated world); the ground-truth outputs are in it and stamped with it."
  duration:
    type: double
    default_value: 0.0
    unit: s
    description: "Stop advancing at this simulated time; 0 = run until stopped."
    validation:
      bounds<>: [0.0, 1000000.0]
