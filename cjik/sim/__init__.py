"""Simulation: the conveyor scene in MuJoCo, the closed loop, its run log, disturbances and
faults. Needs the ``[sim]`` extra (MuJoCo, tqdm)."""

from cjik.optional import require

require("mujoco", "sim", "cjik.sim (the MuJoCo simulation)")
require("tqdm", "sim", "cjik.sim (the MuJoCo simulation)")
