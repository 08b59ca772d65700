# Arena profile: occlusions in flight and tracking-invalid bursts. Per frame while the ball flies a 1%
# chance that it is occluded for 0.05-0.2 s (sent tracking-invalid at its last seen position: about
# two occlusions per throw at 200 Hz), and per visible frame a 0.5% chance of a burst of 2-10
# tracking-invalid frames with positions 0.1-0.3 m off. None of it may end a throw.
# gcs sitl --lockstep --profile arena_occlusions --throws 100 --seed 1
sim:
  mocap:
    ball_occlusion_probability: 0.01
    ball_occlusion_s: [0.05, 0.2]
    ball_invalid_burst_probability: 0.005
    ball_invalid_burst_frames: [2, 10]
