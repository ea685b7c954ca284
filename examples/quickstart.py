"""The library in a few lines: load the bundled scene, track for a second, search
alternates, print the cost breakdown. Run: python examples/quickstart.py"""

from jaxview import xla_flags

xla_flags.configure()  # before the first JAX computation: the CLI's XLA flags, computations inline

import jax  # noqa: E402 (after the flags)
import numpy as np  # noqa: E402

import jaxview as jv  # noqa: E402

scene = jv.load_scene("panel_workspace")  # bundled; or a path to your own scene YAML
# a config that keeps the default workspace searches the scene's (Config.resolve_for_scene)
planner = jv.ViewpointPlanner(scene, jv.Config(global_restarts=256))
q = np.array(scene.q0)
command = np.array(scene.drone_start)
for _ in range(100):  # one second of 100 Hz local steps, the drone assumed on its command
    command = planner.step(command, command, q)
cost, terms = planner.cost(command, q)
alts = planner.search(jax.random.PRNGKey(0), command, q)
print("command after 1 s:", np.round(command, 3))
print(f"view + collision cost: {cost:.4f}", {k: round(v, 4) for k, v in terms.items()})
print("alternates (x, y, z, yaw; cost):")
for pose, c in zip(np.asarray(alts.poses), np.asarray(alts.costs), strict=False):
    print("  ", np.round(pose, 2), round(float(c), 4))
