# Arena profile: the hand hides the ball until well after release: it first appears 0.1 s into its
# flight, already above the detection height, and it is lost from the stream again once it comes
# down (sent untracked). The throw is detected on a young track.
# gcs sitl --lockstep --profile arena_appears_mid_flight --throws 100 --seed 1
sim:
  thrower:
    before_release: hidden
    reveal_delay_s: 0.1
    after_landing: untracked
