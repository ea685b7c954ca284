# Task 1 of the paper: press the e-stop button, turn the stop valve closed.
name: task1
scene: ../scenes/panel_workspace.yaml
steps:
  - {target: e-stop, duration: 6, dwell: 4}
  - {name: e-stop-retreat, position: [0.6, 0.2, 0.6], duration: 3, dwell: 0}
  - {target: stop-valve, duration: 6, dwell: 8}
