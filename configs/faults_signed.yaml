# Fault profile: spoofed commands and setpoints against a vehicle that checks MAVLink 2 signatures.
description: forced disarm and a second ground station's setpoints, with signing on both ends
config: fault_campaign_flight.yaml
faults:
  - {fault: spoof_disarm_forced}
  - {fault: spoof_disarm}
  - {fault: spoof_setpoint}
  - {fault: spoof_heartbeat}
signing: true
