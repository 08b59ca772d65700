# Fault profile: the uplink lost (our setpoints and commands stop reaching the autopilot), the faults that
# the vehicle's own offboard/guided-loss timeout answers. The timeout study of docs/failsafe_timeouts.md
# flies it over sim.autopilot.com_of_loss_t_s (PX4) and sim.ardupilot.guid_timeout_s (ArduPilot):
#   gcs sitl --lockstep --faults faults_uplink --throws N --seed S --set sim.autopilot.com_of_loss_t_s=0.2
description: the uplink lost for 0.3 s, 1 s and for good
config: fault_campaign_flight.yaml
faults:
  - {fault: mavlink_loss_300ms, direction: up}
  - {fault: mavlink_loss_1s, direction: up}
  - {fault: mavlink_loss_for_good, direction: up, weight: 0.3}
