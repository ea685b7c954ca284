"""Hardware shells: the Tello (djitellopy), a motion-capture pose source, the Franka
bridge, the safety supervisor and the hardware run script (`python -m jaxview.hw.run`).

Each driver is thin: it turns sensor data into the arrays `jaxview.pilot.Pilot`
takes, and the pilot's commands into the device's protocol. Only the drivers
import device libraries, and only when constructed.
"""
