"""Hardware shells: the Tello (djitellopy), a motion-capture pose source, the Franka
bridge, the safety supervisor and the hardware run script (`python -m hw.run`)."""
