# Task 2: turn off both circuit breakers, the three light switches and the quiet switch.
name: task2
scene: ../scenes/panel_workspace.yaml
steps:
  - {target: breaker-1, duration: 6, dwell: 3}
  - {target: breaker-2, duration: 3, dwell: 3}
  - {target: light-switch-1, duration: 5, dwell: 2}
  - {target: light-switch-2, duration: 3, dwell: 2}
  - {target: light-switch-3, duration: 3, dwell: 2}
  - {target: quiet-switch, duration: 6, dwell: 3}
