# Fault profile: every fault of the catalogue (the outages for good and reboots less often: each costs a landing).
description: everything, mixed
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
  - {fault: mocap_burst_loss}
  - {fault: mocap_delay_jitter}
  - {fault: mocap_reorder}
  - {fault: mocap_duplicates}
  - {fault: mocap_garbage}
  - {fault: mocap_truncated}
  - {fault: mocap_oversized}
  - {fault: mocap_non_finite}
  - {fault: mavlink_loss_300ms}
  - {fault: mavlink_loss_1s}
  - {fault: mavlink_loss_for_good, weight: 0.3}
  - {fault: mavlink_burst_loss}
  - {fault: mavlink_delay_jitter}
  - {fault: mavlink_reorder}
  - {fault: mavlink_duplicates}
  - {fault: mavlink_garbage}
  - {fault: mavlink_truncated}
  - {fault: mavlink_oversized}
  - {fault: mavlink_non_finite}
  - {fault: spoof_disarm}
  - {fault: spoof_setpoint}
  - {fault: spoof_heartbeat}
  - {fault: vehicle_reboot, weight: 0.3}
  - {fault: clock_step_forward}
  - {fault: clock_step_back}
