# The flight the fault campaign flies (the profiles configs/faults_*.yaml name it): the defaults, except
# - the vehicle's offboard-loss timeout (PX4 COM_OF_LOSS_T) is short, at the preflight's lower bound.
#   PX4 keeps flying the last body-rate setpoint until it expires: with 0.5 s a 300 ms loss of the
#   uplink mid-interception ended in a crash (README: faults and failsafes); with 0.1 s the vehicle's
#   own failsafe (Land) takes over after 0.1 s and hands back to offboard when setpoints return;
#   ArduPilot's GUID_TIMEOUT likewise (--autopilot ardupilot): after 0.1 s the vehicle levels and holds
#   altitude in GUIDED_NOGPS until setpoints return (docs/failsafe_timeouts.md: both timeouts measured);
# - throws come every 2.5 s once the vehicle hovers (default 4 s): more interceptions per minute
#   of flight to inject faults into;
# - the ball is a rigid body (natnet.ball_source and sim.mocap.ball_as): the faults ball_untracked
#   and ball_absent act on the ball body's tracking-valid flag and presence. The ball as a marker,
#   with strays, ghosts and delivery stalls, is the arena_markers_hard profile of gcs campaign.
natnet:
  ball_source: rigid_body
sim:
  mocap:
    ball_as: rigid_body
  autopilot:
    com_of_loss_t_s: 0.1
  ardupilot:
    guid_timeout_s: 0.1
  thrower:
    interval_s: 2.5
