# A cluttered panel workspace like the paper's study (Fig. "Workspace and tasks"),
# sized for a Franka Panda whose base is the world origin. 16 planes.
name: panel-workspace
workspace: {min: [-2.0, -2.0, 0.2], max: [2.0, 2.0, 2.0]}
arm: {model: panda, q0: [0, -0.34, 0, -1.66, 0, 1.32, 0.8]}
drone: {start: [-0.4, -0.9, 0.9, 0.84]}
planes:
  - {name: table, center: [0.4, 0.0, 0.0], normal: [0, 0, 1], u: [1, 0, 0], size: [1.0, 1.2]}
  - {name: front-panel, center: [0.8, 0.0, 0.55], normal: [-1, 0, 0], u: [0, 1, 0], size: [1.1, 1.0]}
  - {name: left-panel, center: [0.55, 0.55, 0.55], normal: [0, -1, 0], u: [1, 0, 0], size: [0.5, 1.0]}
  - {name: right-panel, center: [0.55, -0.55, 0.55], normal: [0, 1, 0], u: [1, 0, 0], size: [0.5, 1.0]}
  - {name: breaker-box-front, center: [0.525, 0.47, 0.7], normal: [0, -1, 0], u: [1, 0, 0], size: [0.25, 0.2]}
  - {name: breaker-box-top, center: [0.525, 0.51, 0.8], normal: [0, 0, 1], u: [1, 0, 0], size: [0.25, 0.08]}
  - {name: breaker-box-bottom, center: [0.525, 0.51, 0.6], normal: [0, 0, -1], u: [1, 0, 0], size: [0.25, 0.08]}
  - {name: breaker-box-left, center: [0.4, 0.51, 0.7], normal: [-1, 0, 0], u: [0, 1, 0], size: [0.08, 0.2]}
  - {name: breaker-box-right, center: [0.65, 0.51, 0.7], normal: [1, 0, 0], u: [0, 1, 0], size: [0.08, 0.2]}
  - {name: valve-box-front, center: [0.7, -0.25, 0.375], normal: [-1, 0, 0], u: [0, 1, 0], size: [0.2, 0.15]}
  - {name: valve-box-top, center: [0.75, -0.25, 0.45], normal: [0, 0, 1], u: [0, 1, 0], size: [0.2, 0.1]}
  - {name: valve-box-left, center: [0.75, -0.15, 0.375], normal: [0, 1, 0], u: [1, 0, 0], size: [0.1, 0.15]}
  - {name: valve-box-right, center: [0.75, -0.35, 0.375], normal: [0, -1, 0], u: [1, 0, 0], size: [0.1, 0.15]}
  - {name: shelf, center: [0.55, -0.45, 0.3], normal: [0, 0, 1], u: [1, 0, 0], size: [0.5, 0.2]}
  - {name: back-wall, center: [-1.2, 0.0, 1.0], normal: [1, 0, 0], u: [0, 1, 0], size: [3.0, 2.0]}
  - {name: side-wall, center: [0.3, 1.6, 1.0], normal: [0, -1, 0], u: [1, 0, 0], size: [3.0, 2.0]}
targets:
  - {name: e-stop, position: [0.74, 0.2, 0.6]}
  - {name: stop-valve, position: [0.64, -0.25, 0.375]}
  - {name: breaker-1, position: [0.48, 0.41, 0.7]}
  - {name: breaker-2, position: [0.58, 0.41, 0.7]}
  - {name: light-switch-1, position: [0.42, 0.49, 0.45]}
  - {name: light-switch-2, position: [0.52, 0.49, 0.45]}
  - {name: light-switch-3, position: [0.62, 0.49, 0.45]}
  - {name: quiet-switch, position: [0.33, 0.49, 0.78]}
  - {name: pressure-valve, position: [0.55, -0.49, 0.6]}
  - {name: toggle-switch, position: [0.45, -0.49, 0.42]}
