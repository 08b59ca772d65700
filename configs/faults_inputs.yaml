# Fault profile: bad input on every edge, and the host clock. gcs sitl --lockstep --faults configs/faults_inputs.yaml --throws N
description: garbage, truncated, oversized and non-finite datagrams on both links and directions; host clock steps
config: fault_campaign_flight.yaml
faults:
  - {fault: mocap_garbage}
  - {fault: mocap_truncated}
  - {fault: mocap_oversized}
  - {fault: mocap_non_finite}
  - {fault: mavlink_garbage}
  - {fault: mavlink_truncated}
  - {fault: mavlink_oversized}
  - {fault: mavlink_non_finite}
  - {fault: clock_step_forward}
  - {fault: clock_step_back}
