# Full-stack tests: the paper scenario with a 320x240 camera (same field of view) so that the
# three nodes keep up on a shared 2-core machine; everything else as config/sim.yaml.
cameras:
  - name: kinect
    width: 320
    height: 240
