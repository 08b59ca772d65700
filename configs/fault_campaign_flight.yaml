# The flight the fault campaign flies (the profiles configs/faults_*.yaml name it): the defaults, except
# - the vehicle's offboard-loss timeout (PX4 COM_OF_LOSS_T) is short. PX4 keeps flying the last
#   body-rate setpoint until it expires: with 0.5 s a 300 ms loss of the uplink mid-interception
#   ended in a 6 m/s crash (README, table of failsafes); with 0.1 s the vehicle's own failsafe
#   takes over after 0.1 s and the GCS takes offboard back when its setpoints get through again;
# - throws come every 2.5 s once the vehicle hovers (default 4 s): more interceptions per minute
#   of flight to inject faults into.
sim:
  link:
    offboard_timeout_s: 0.1
  thrower:
    interval_s: 2.5
