"""Experiments on the simulator: task files, metrics, figures, studies, stress sweeps and the
bench. Needs the ``[sim]`` extra."""

from cjik.optional import require

require("mujoco", "sim", "cjik.experiments")
