# Task 3: turn the pressure valve to 20 psi, turn off the toggle switch.
name: task3
scene: ../scenes/panel_workspace.yaml
steps:
  - {target: pressure-valve, duration: 6, dwell: 8}
  - {target: toggle-switch, duration: 4, dwell: 3}
