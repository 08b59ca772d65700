# Simulator stress test: worse lags and latency than the controller assumes, more mocap loss.
# gcs sitl --lockstep --config configs/sim_harsh.yaml --throws 30 --seed 9
sim:
  vehicle:
    rate_time_constant_s: 0.03
    thrust_time_constant_s: 0.03
    command_latency_s: 0.015
    a_full_mps2: 21.5
    linear_drag_per_s: 0.1
  mocap:
    position_noise_m: 0.001
    ball_noise_m: 0.002
    latency_s: 0.01
    drop_probability: 0.05
    invalid_probability: 0.02
