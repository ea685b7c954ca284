# mocap -> the arm's base frame: p_base = rotation @ up @ p_mocap + translation.
# Motive streams Y-up by default (mocap_up: y turns it Z-up); rotation then takes that Z-up
# mocap frame to the base, and translation (m) is the mocap origin in the base frame.
# Measure both with a rigid body on the arm's base; the values below are placeholders.
mocap_up: y
rotation: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
translation: [0.0, 0.0, 0.0]
