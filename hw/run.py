"""The hardware run script: fly the planner on a real Tello around a real Franka.

    python hw/run.py --scene panel_workspace --tello 192.168.10.1 --mocap-port 5005 \
        --franka 172.16.0.2:5006 --teleop-port 5007

A thin entry point: everything lives in the installed package as
`jaxview.hw.run` (the same as ``python -m jaxview.hw.run``); ``--help`` lists
the options.
"""

from jaxview.hw.run import main

if __name__ == "__main__":
    raise SystemExit(main(restore_logging=False))
