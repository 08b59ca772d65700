# Example for a real arena: a PX4 vehicle on a telemetry radio or Wi-Fi bridge, Motive on the LAN.
# Only the fields that differ from configs/default.yaml are named; see README "Config reference".
vehicle:
  a_min_mps2: 3.5          # measure: the thrust at which the vehicle still holds attitude well
  a_max_mps2: 16.0         # keep ~10% below what the motors really give
  jerk_max_mps3: [50.0, 50.0, 50.0]
  body_rate_max_radps: 6.0
  thrust_map:
    kind: quadratic        # PX4 with THR_MDL_FAC = 1 behaves close to this
    a_full_mps2: 22.0      # mass-normalised thrust at throttle 1.0 (from a hover-throttle test)
arena:
  volume_min_m: [-2.5, -2.0, 0.4]
  volume_max_m: [2.5, 2.0, 3.0]
  hover_point_m: [0.0, 0.0, 1.4]
  home_point_m: [0.0, 0.0, 0.0]
  ned_from_arena: [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]
mavlink:
  url: "udpin:0.0.0.0:14550"   # where the vehicle (or mavlink-router) sends
  target_system: 1
natnet:
  server_ip: "192.0.2.10"      # the Motive PC (documentation address: replace)
  local_ip: "192.0.2.20"       # this computer's address on the mocap network
  command_port: 1510
  vehicle_body: "quad1"        # rigid-body name in Motive, or "#<id>"
  ball_body: "#7"
  arena_from_mocap: [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]   # Motive Y-up
  latency_s: 0.008
controller:
  command_latency_s: 0.015
