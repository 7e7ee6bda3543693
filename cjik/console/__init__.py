"""The operator's console: one browser page that shows the scene and the opening, takes a
held deadman and held jog keys, and says why the arm slows down or stops.

- :mod:`cjik.console.operator`: the page's inputs as a teleoperation device (hold to
  enable, jog keys, speed, frame, pose target, emergency stop) and who holds control.
- :mod:`cjik.console.geometry`: the scene's geometry and poses as the page draws them.
- :mod:`cjik.console.backends`: where the commands go — the task's MuJoCo scene in this
  process at real time (``--sim``), or ``cjik bridge`` over DDS (``--domain N``).
- :mod:`cjik.console.server`: the HTTP page, its JSON API and its WebSocket (``websockets``),
  behind a token, on 127.0.0.1 by default.

A contact the joint torques feel (a task with ``[sensing]``, or a bridge with it) shows as
the state ``contact`` and a line on the page — the force, its direction in the plate,
whether it is still felt, the reaction (backing off, holding, re-registering); Reset then
resumes from the hold (:mod:`cjik.console.backends`).

``cjik console [TASK] [--sim | --domain N] [--host H] [--port P] [--token T]`` serves it
(the ``[console]`` extra).
"""
