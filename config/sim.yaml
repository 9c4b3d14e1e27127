# Simulation defaults for mvee_avoidance.sim (loaded and validated by
# mvee_avoidance.sim.config.load_sim_config; a user file needs only the keys it changes, it is
# merged over this one). Units: metres, seconds, Hz; angles in degrees only where a key says _deg.
# World frame = the arm's base frame: z up, the arm's first joint at the origin.

physics:
  rate_hz: 240.0                 # fixed physics step rate (pybullet fixedTimeStep = 1 / rate_hz)
  gravity: [0.0, 0.0, -9.81]
  solver_iterations: 50          # pybullet numSolverIterations
  position_gain: 0.3             # pybullet POSITION_CONTROL positionGain (servo stiffness, 0..1]
  velocity_gain: 1.0             # pybullet POSITION_CONTROL velocityGain (servo damping, 0..1]
  max_joint_acceleration: 15.0   # rad/s^2 (typical of 7-DOF cobot drives; the URDF has none): the
                                 # servo setpoints move toward a command within this and the URDF's
                                 # velocity limits; null = velocity limits only

world:
  urdf: null                     # null = the package's arm (urdf/mvee_arm.urdf); else a 7-DOF URDF path
  initial_joint_positions: null  # null = all zeros (the arm vertical); else 7 values, radians
  floor_z: -0.75                 # floor height; the arm stands on a pedestal from the floor up
  floor_half_extent: 6.0         # the floor is a square box this far out from the origin
  pedestal_top_z: 0.0            # the arm's base sits on the pedestal's top face
  pedestal_half_extents: [0.15, 0.15]   # x, y half sizes of the pedestal box
  static_boxes: []               # extra static boxes: [{center: [x, y, z], half_extents: [hx, hy, hz], rpy: [r, p, y]}]

cameras:                         # the first camera is the default; add entries for more cameras
  - name: kinect
    frame_id: camera_depth_optical_frame
    width: 640
    height: 480
    fov_deg: [58.5, 46.6]        # horizontal, vertical (Kinect v1); fx = (width / 2) / tan(h / 2)
    intrinsics: null             # null = from fov_deg with the principal point at the centre;
                                 # else {fx: , fy: , cx: , cy: } in pixels (overrides fov_deg)
    clip: [0.3, 6.0]             # renderer near / far planes (must enclose range)
    range: [0.5, 4.5]            # readings outside [min, max] are no reading (0 in 16UC1)
    rate_hz: 30.0
    pose:                        # either {eye, target, up} or {position, quaternion (x, y, z, w)}
      eye: [1.6, 1.2, 1.1]       # of the optical frame (REP 103: x right, y down, z forward)
      target: [0.3, -0.3, 0.2]
      up: [0.0, 0.0, 1.0]
    static_cache: true           # render floor/pedestal/static boxes once and composite (exact)
    renderer: analytic           # analytic (default): exact ray casting of the arm's and people's
                                 # primitives, about 2.5x faster than tiny and the only way to 2x real
                                 # time with a 640x480 camera at 30 Hz (benchmarks/bench_sim.py);
                                 # tiny: pybullet TinyRenderer's z-buffer (tessellated shapes, about
                                 # 1 mm off on the people, 5 mm on the arm's spheres). Static scenery
                                 # and mesh arms are always drawn by TinyRenderer.
    noise:
      enabled: true              # master switch: false = exact depth (still limited to range)
      axial: [0.0012, 0.0019, 0.4]   # sigma(z) = a + b (z - z0)^2, metres (Kinect v1 axial noise)
      quantize: true             # 1 mm steps (as 16UC1) in the 32FC1 output too
      edge_dropout: 0.5          # probability that a pixel at a depth discontinuity is missing
      edge_jump: [0.02, 0.01]    # discontinuity when a 4-neighbour differs by > j0 + j2 z^2 (m)
      edge_width_px: 1           # discontinuity band half-width, pixels
      projector_baseline: 0.075  # IR projector offset along the optical x axis (m); it casts the
                                 # depth shadows left of objects; 0 = no shadows

scenario:
  name: paper                    # paper | reach | walk | random, or a list of them (several people)
  seed: 0                        # seeds random motions and the camera noise
  shared_space_radius: 1.2       # horizontal distance from the arm's axis that counts as shared space
  body_height: 1.75              # adult stature the body dimensions are scaled to
  paper:                         # METHOD.md section 8
    reach_target: [0.05, -0.25, 0.41]   # the hand's closest point: the elbow of the goal posture
    approach_direction: [1.0, 0.0]      # horizontal, from the target toward where the person comes from
    reach_arm: right
    t_enter: 10.0                # enters the shared space
    t_closest: 28.0              # hand at reach_target
    t_gone: 30.0                 # out of the shared space again
    walk_distance: 3.0           # length of the walk in
    walk_speed: 0.8              # peak walking speed (m/s)
    reach_duration: 4.0          # hand travel from rest to the target, ending at t_closest
    withdraw_duration: 0.8       # hand travel back to rest
    leave_speed: 1.2             # peak speed when stepping back out of the shared space (m/s)
    reach_extension: 0.9         # shoulder-to-target distance as a fraction of the arm's length
  reach:
    reach_target: [0.35, -0.45, 0.35]
    approach_direction: [1.0, -0.4]
    reach_arm: right
    t_start: 2.0
    reach_duration: 1.2
    hold_duration: 1.0
    withdraw_duration: 1.0
    pause_duration: 2.0
    repetitions: 3
    reach_extension: 0.9
  walk:
    start: [0.75, 2.8]           # pelvis ground point where the walk starts (x, y)
    end: [0.75, -2.8]
    t_start: 1.0
    walk_speed: 1.2
  random:
    people: 2
    duration: 120.0              # the motions are planned this far; people stand still afterwards
    region_radius: [0.6, 2.6]    # pelvis distance from the arm's axis (min keeps them off the pedestal)
    walk_speed: [0.4, 1.6]
    pause_duration: [0.5, 4.0]
    reach_probability: 0.5
    reach_box: [[-0.6, -0.8, -0.1], [0.6, 0.6, 0.9]]  # reach targets are drawn in this box
    reach_duration: [0.7, 2.5]
    hold_duration: [0.2, 2.0]
