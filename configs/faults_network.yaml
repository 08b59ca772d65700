# Fault profile: a bad network on both links, both directions. gcs sitl --lockstep --faults configs/faults_network.yaml --throws N
description: 20% burst loss, delay with jitter up to 50 ms, reordering, duplicates
config: fault_campaign_flight.yaml
faults:
  - {fault: mocap_burst_loss}
  - {fault: mocap_delay_jitter}
  - {fault: mocap_reorder}
  - {fault: mocap_duplicates}
  - {fault: mavlink_burst_loss}
  - {fault: mavlink_delay_jitter}
  - {fault: mavlink_reorder}
  - {fault: mavlink_duplicates}
