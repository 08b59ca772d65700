# Arena profile: the ball leaves the mocap stream after it comes down. Motive keeps sending the rigid
# body with tracking-valid cleared (a ball under a net, caught, out of the volume); here that starts
# once its centre falls below 0.1 m, above the controller's landed height (ball.landed_height_m), so
# the controller never sees it land and must let the track and the throw expire.
# gcs sitl --lockstep --profile arena_untracked_after_landing --throws 100 --seed 1
sim:
  thrower:
    after_landing: untracked
    untracked_below_m: 0.1
