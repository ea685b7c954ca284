# A hardware YAML for a flight: python -m jaxview.hw.run --config lab.yaml
# (python -m jaxview.hw.run --sim --config lab.yaml runs the same settings against simulated twins).
# Every field is optional; the values here are the defaults unless marked "lab".
scene: panel_workspace          # scene YAML or bundled scene name; its workspace is the geofence
duration_s: 600                 # s, then hover and land
takeoff: true                   # false: the drone is already flying (it still lands at the end)
restarts: 128                   # global-search restarts per 5 Hz call

tello:
  host: 192.168.10.1            # the Tello's own access point
  port: 8889
  response_timeout_s: 2.0
  video: true                   # lab: the camera to rerun (--save FILE.rrd) as drone/camera/image

mocap:
  kind: natnet                  # lab: OptiTrack Motive (udp: JSON datagrams {"t", "pose"})
  server: 192.168.1.20          # lab: the Motive PC; only its datagrams are accepted
  host: 0.0.0.0                 # local address to listen on
  port: 5005                    # udp only: where the pose datagrams arrive
  # peer: 192.168.1.30          # udp only: the only sender accepted (absent: any; loopback is safer)
  rigid_body: 1                 # lab: the drone's rigid-body id in Motive
  calibration: mocap_to_base.yaml   # lab: Motive (Y-up) to the arm's base frame, see jaxview.hw.natnet

franka:
  kind: libfranka               # lab: the robot through franky (none | bridge | libfranka | dry_run)
  host: 172.16.0.2              # lab: the robot's FCI address (bridge: the bridge's; required for both)
  port: 5006                    # bridge only: the bridge's port for joint targets ...
  listen_port: 5006             # ... and where its joint states arrive

operator:
  kind: gamepad                 # lab: pygame joystick (none | udp | gamepad)
  port: 5007                    # udp only: where the operator's JSON datagrams arrive
  # heartbeat_s: 0.5            # udp only: a heard sender silent this long is a lost link (land); off if absent
  mapping:                      # optional: changes to the default Xbox mapping (jaxview.hw.gamepad;
    deadzone: 0.15              # python -m jaxview.hw.gamepad --raw shows a pad's numbers)

rc:                             # rc integers per m/s, rad/s: measure with jaxview characterize --rc
  per_mps_h: 100.0
  per_mps_v: 100.0
  per_radps: 50.0

safety:
  command_hover_s: 0.1          # newest planner command older: hover ...
  command_land_s: 1.0           # ... then land
  pose_hover_s: 0.15            # newest mocap pose older: hover ...
  pose_land_s: 1.0              # ... then land
  drone_silent_s: 0.5           # no state packet from the drone for this long: hover, land
  heartbeat_s: 0.25             # the control thread silent this long: the watchdog lands
  min_battery_pct: 15.0
  geofence_margin_m: 0.3        # outside the scene workspace by more: land
  land_timeout_s: 3.0           # per attempt; land is re-sent until acknowledged ...
  land_attempts: 5              # ... this many times at most
  join_timeout_s: 0.5           # each thread is joined this long after landing
  arm_silent_s: 0.5             # the arm's joint state older (an arm configured): land
  operator_lost_s: 1.0          # the operator's device reports disconnected this long: land
  hover_land_s: 3.0             # hovering for a fault without a break this long: land
  pose_frozen_m: 0.1            # the rc flew this far (m) while the mocap pose stood bitwise still: land ...
  pose_frozen_s: 1.0            # ... or the pose stood still this long (s) whatever the rc
