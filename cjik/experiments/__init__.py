"""Experiments on the simulator: task files, metrics, figures, studies, stress sweeps and the
bench. They need the ``[sim]`` extra, each module asking for it when it is imported (one
:class:`cjik.MissingExtraError`); the package itself imports nothing, so the parts a robot
computer uses run on the core alone: :mod:`cjik.experiments.taskhead` (a task's robot and
insertion constraint, for ``cjik bridge``, ``cjik operator`` and ``cjik tasks``) and
:mod:`cjik.experiments.jsonio` (strict JSON)."""
