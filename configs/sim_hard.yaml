# The hard throw envelope: released 3-5 m away from 1-2 m high, 0.6-1.1 s of flight, aimed
# within 1.6 m of the hover point (horizontally; height within +-0.3 m of it), drag 0.01-0.15 1/m.
# gcs sitl --lockstep --profile sim_hard --throws 200 --seed 1   (strategies: gcs campaign --strategies)
sim:
  thrower:
    distance_m: [3.0, 5.0]
    flight_time_s: [0.6, 1.1]
    aim_radius_m: 1.6
    drag_per_m: [0.01, 0.15]
    release_height_m: [1.0, 2.0]
