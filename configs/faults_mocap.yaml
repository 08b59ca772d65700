# Fault profile: the motion-capture link. gcs sitl --lockstep --faults configs/faults_mocap.yaml --throws N
description: mocap outages (both directions), the ball's track, Motive's frame numbering
config: fault_campaign_flight.yaml
faults:
  - {fault: mocap_loss_50ms}
  - {fault: mocap_loss_200ms}
  - {fault: mocap_loss_1s}
  - {fault: mocap_loss_for_good, weight: 0.3}
  - {fault: ball_untracked}
  - {fault: ball_absent}
  - {fault: mocap_frames_jump}
  - {fault: mocap_frames_restart}
