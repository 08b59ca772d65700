# Arena profile: the hard throw envelope of sim_hard, streamed as a real OptiTrack arena streams it.
# The ball is one unlabeled marker (labeled-marker list, model id 0, params 0x12, 4 cm), absent while
# unseen, whose id changes when it is lost and found and now and then (1 % per frame) by itself.
# Beside it: 4 static strays (floor, walls, near the thrower; each missing 5 % of frames), a marker on
# the thrower's hand (it holds the ball visibly: wobble, wind-up, then a short follow-through that
# stops near the release point), ghosts at 5 Hz (1-3 frames each, some near the ball or the
# vehicle), and delivery stalls of 0.1-0.2 s about every 10 s after which the held frames come
# bunched, each stamped with its own capture time.
# gcs sitl --lockstep --profile arena_markers_hard --throws 200 --seed 1
# The controller takes the ball from the markers (natnet.ball_source, the GCS side):
natnet:
  ball_source: markers
sim:
  thrower:
    distance_m: [3.0, 5.0]
    flight_time_s: [0.6, 1.1]
    aim_radius_m: 1.6
    drag_per_m: [0.01, 0.15]
    release_height_m: [1.0, 2.0]
    before_release: hand
    hold_s: 0.8
    hand_wobble_m: 0.03
    hand_wobble_hz: 2.0
    windup_s: 0.15
    hand_marker: true
  mocap:
    ball_as: marker
    marker_id_change_probability: 0.01
    strays: 4
    stray_absent_probability: 0.05
    ghost_rate_hz: 5.0
    stall_every_s: 10.0
    stall_s: [0.1, 0.2]
    stall_then: burst
