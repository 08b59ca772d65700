# Arena profile: the ball is visible in the thrower's hand before release, moving non-ballistically
# (a 3 cm wobble at 2 Hz, then a 0.15 s wind-up that accelerates it to the release velocity at the
# release point). None of it may count as a throw; the flight after release must.
# gcs sitl --lockstep --profile arena_hand_visible --throws 100 --seed 1
sim:
  thrower:
    before_release: hand
    hold_s: 0.8
    hand_wobble_m: 0.03
    hand_wobble_hz: 2.0
    windup_s: 0.15
