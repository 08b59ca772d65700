# Bursts: two balls a throw, the second released 0.8 s after the first, in the easy envelope (the
# default thrower: released 3-5 m away from 1.0-1.6 m high, 0.8-1.5 s of flight, aimed within 0.8 m
# of the hover point), the balls streamed as unlabeled markers. Every ball has its own result, hit
# or miss from true states (sim.thrower.burst), and counts as a throw: --throws 20 is 10 pairs.
# The harness matches each ball's result to the controller's record of that ball by where its track
# was first seen (gcs/harness/matching.py) and gives per-ball and per-burst figures (the summary's
# "bursts"). With ball_markers.max_balls 3 the controller tracks every ball and flies chains
# (docs/multi_interception.md: the controller, flying chains).
# gcs sitl --lockstep --profile bursts --throws 20 --seed 1
# gcs campaign --only bursts --throws 20 --seed 1     (gcs campaign --bursts: 200 pairs, the target's run)
natnet:
  ball_source: markers
ball_markers:
  max_balls: 3
sim:
  thrower:
    burst: 2
    burst_gap_s: [0.8, 0.8]
mission:
  # the first ball's time late in its window (0.5: the middle, the single-ball default): a second ball
  # thrown 0.8 s later is then seen while the first interception is still far enough ahead to choose a
  # chain through both. 80 pairs (docs/multi_interception.md): seed 1 0.5 66/79, 0.7 71/79, 0.85 72/78,
  # 1.0 67/78; seed 2 0.5 62/77, 0.85 67/79; held out, seed 3: 0.5 67/79, 0.85 73/80
  window_fraction: 0.85
