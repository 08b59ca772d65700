# Arena profile: Motive streaming at 240 Hz (its usual rates are 100, 240 and 360 Hz); the controller
# ticks on each frame (controller.rate_hz set to the frame rate, as tick_source: mocap does in real time).
# gcs sitl --lockstep --profile mocap_240hz --throws 100 --seed 1
controller:
  rate_hz: 240.0
sim:
  mocap:
    rate_hz: 240.0
