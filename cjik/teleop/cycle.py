r"""The compiled part of :class:`cjik.Teleop`'s cycle (``cjik/_kernel/cycle.cpp``).

:meth:`Teleop.update <cjik.Teleop.update>` spends most of its time, in Python, on a handful of
small computations around the step: the reference pose moved by the last twist and capped
to lead the measured pose by at most ``max_lead``, the pose law (eq. 21-22), the opening's
distance from the link axis and its depth along the inserted link, and at q⁺ = q + θ̇T the
slow-downs' numbers — σ_min(J_r) (J_e on null(A), as :meth:`cjik.Solver.sigma_min_at`), the
depth, the range-end factor — and the operator's twist ramped at the acceleration limits.
:class:`CompiledCycle` does them in C++ on the same Pinocchio
model (three calls: :attr:`lead`, :attr:`rescale`, :attr:`next`; and :data:`ramp`, the
operator's twist brought towards its command at the acceleration limits); the readable path in
:mod:`cjik.teleop.controller` stays the reference and the tests hold both to the same
numbers.

It covers what the step kernel covers (:func:`eligible`): a material insertion point
(:class:`cjik.InsertionConstraint`), the full 6-D task, at most 16 joints; anything else runs
the readable path.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cjik.constraints.insertion import InsertionConstraint
from cjik.control.pose import PoseLaw
from cjik.model.robot import Robot
from cjik.solvers.kernel import load_extension

_cycle, _WHY = load_extension("_cycle", "the compiled teleop cycle")

#: ``ramp(target, smooth, a_linear, a_angular, dt)``: ``smooth`` moved in place towards
#: ``target`` (float64 6-vectors, world twists) with each part's change limited in norm to
#: a·dt; returns the time the limits still need, max(‖Δv‖/a_v, ‖Δω‖/a_ω) [s]
ramp = None if _cycle is None else _cycle.ramp

#: offsets in :attr:`CompiledCycle.out` (cycle.cpp: Lead) and :attr:`CompiledCycle.after`
#: (cycle.cpp: Next)
U, DISTANCE, DEPTH, SIGMA_HERE = slice(0, 6), 6, 7, 8
SIGMA, DEPTH_NEXT, RANGE_SCALE, RANGE_JOINT = 0, 1, 2, 3


def status() -> str:
    """ "available", or why the compiled cycle is not (Teleop then runs the readable path)."""
    return "available" if _cycle is not None else _WHY


def eligible(robot: Robot, constraint: InsertionConstraint, solver: Any) -> bool:
    """Whether the compiled cycle covers a controller of this robot, constraint and solver
    (module docstring)."""
    return (
        _cycle is not None
        and type(constraint) is InsertionConstraint
        and getattr(solver, "task", "full") == "full"
        and robot.model.nq == robot.nv <= 16
    )


class CompiledCycle:
    """The kernel of one :class:`cjik.Teleop`: its robot, constraint, pose law, options
    (:class:`cjik.TeleopOptions`: the lead, the range-end slow-down) and the inserted
    link's segment ((start, end) in the body frame, or None), with its output buffers.

    Attributes:
        lead: ``lead(q, v_last, dt, twist, out)`` — the reference moved by v_last over dt and
            capped, ū for ``twist`` into ``out[U]``, the axis distance, the depth and
            σ_min(J_r) at q.
        rescale: ``rescale(s, twist, out)`` — the reference s of the way from the pose, ū for
            s · twist into ``out[U]``.
        next: ``next(q, qdot, T, after)`` — σ_min(J_r), the depth and the range-end factor
            (and its joint, −1 for none) at q + θ̇T.
        out, after: the output buffers (float64).
    """

    def __init__(
        self,
        robot: Robot,
        c: InsertionConstraint,
        law: PoseLaw,
        o: Any,
        segment: tuple[np.ndarray, np.ndarray] | None,
    ) -> None:
        assert _cycle is not None
        lower, upper = robot.position_limits
        start, end = (np.zeros(3), np.ones(3)) if segment is None else segment
        f64 = np.ascontiguousarray
        self.kernel = _cycle.CycleKernel(
            robot.model.saveToString(),
            int(robot.ee_frame_id),
            int(c.frame_id),
            f64(c.placement.homogeneous, dtype=float),
            f64(c.Lambda, dtype=float),
            f64(law.Kp, dtype=float),
            f64(law.Ko, dtype=float),
            float(o.max_lead[0]),
            float(o.max_lead[1]),
            f64(start, dtype=float),
            f64(end, dtype=float),
            segment is not None,
            f64(lower, dtype=float),
            f64(upper, dtype=float),
            float(o.range_slow),
            float(o.range_halt),
        )
        self.lead = self.kernel.lead_function()
        self.rescale = self.kernel.rescale_function()
        self.next = self.kernel.next_function()
        self.out = np.zeros(_cycle.LEAD_SIZE)
        self.after = np.zeros(_cycle.NEXT_SIZE)
        self._opening_version = -1

    def sync_opening(self, constraint: InsertionConstraint) -> None:
        """Send the constraint's opening when it changed (engage, reset)."""
        if constraint.version != self._opening_version and constraint.opening is not None:
            self.kernel.set_opening(np.ascontiguousarray(constraint.opening, dtype=float))
            self._opening_version = constraint.version
