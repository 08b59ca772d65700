"""sim_bridge: the vehicle and the arena, simulated, behind the same sockets as the real ones.

- ``quad``, ``ball``, ``thrower``: pure physics, steppable with an explicit dt.
- ``autopilot``: PX4's commander as PX4's code has it: modes, arming, offboard, failsafes, auto-disarm (pure);
  ``px4_params``: the PX4 parameters it reports and acts on (``sim.autopilot``).
- ``ardupilot``: ArduPilot Copter as its source has it (``sim.autopilot.kind: ardupilot``), its parameters in
  ``ardupilot_params`` (``sim.ardupilot``) and its endpoint in ``ardupilot_link``; the same physics.
- ``vehicle_link``: MAVLink 2 endpoint (pymavlink codec; PX4's parameter encoding in ``param_encoding``)
  over a DatagramTransport.
- ``mocap_server``: NatNet server, with the simulator's own codec (``natnet_encoder`` out,
  ``natnet_requests`` in), written apart from ``gcs.io.natnet`` so that each checks the other.
- ``sim_frames``: the simulator's own frame conversions (arena/FLU, NED/FRD, mocap), apart from
  ``gcs.io.frames`` for the same reason.
- ``world``: owns all of them on one clock. In-process::

      net = MemoryNetwork()                      # or omit: real loopback UDP
      world = World(cfg, network=net)            # MAVLink at world.mavlink_address,
      world.step_until(2.0)                      # NatNet at world.mocap_address
      world.vehicle, world.ball, world.results   # true states and throw results

- ``__main__``: ``sim-bridge [--config F] [--duration S] [--throws N]`` in real time.
"""
