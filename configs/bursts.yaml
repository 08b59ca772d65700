# Bursts: two balls a throw, the second released 0.8 s after the first, in the easy envelope (the
# default thrower: released 3-5 m away from 1.0-1.6 m high, 0.8-1.5 s of flight, aimed within 0.8 m
# of the hover point), the balls streamed as unlabeled markers. Every ball has its own result, hit
# or miss from true states (sim.thrower.burst). The controller does not fly chains yet
# (docs/multi_interception.md: the planner and the choice are there, the loop is not): it
# intercepts one ball at a time, so this profile measures that.
# gcs sitl --lockstep --profile bursts --throws 20 --seed 1
natnet:
  ball_source: markers
sim:
  thrower:
    burst: 2
    burst_gap_s: [0.8, 0.8]
