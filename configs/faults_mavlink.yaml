# Fault profile: the MAVLink link and the vehicle. gcs sitl --lockstep --faults configs/faults_mavlink.yaml --throws N
description: MAVLink outages (both directions), packets from other systems, vehicle reboots
config: fault_campaign_flight.yaml
faults:
  - {fault: mavlink_loss_300ms}
  - {fault: mavlink_loss_1s}
  - {fault: mavlink_loss_for_good, weight: 0.3}
  - {fault: spoof_disarm}
  - {fault: spoof_setpoint}
  - {fault: spoof_heartbeat}
  - {fault: vehicle_reboot, weight: 0.3}
