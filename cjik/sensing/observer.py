r"""External joint torques from measured joint torques: the generalised-momentum observer.

The rigid-body dynamics of the links, with τ the joint torques the drives put into the
links (what a joint torque sensor between gear and link reads) and τ_ext the torque of
external forces (a contact):

.. math::  M(q)\,\ddot q + C(q,\dot q)\,\dot q + g(q) = \tau + \tau_{ext}

With the generalised momentum p = M(q) q̇ and Ṁ = C + Cᵀ (true of Pinocchio's C),
ṗ = τ + Cᵀ(q, q̇) q̇ − g(q) + τ_ext: no joint acceleration appears. The residual

.. math::  r(t) = K_O \Big(p(t) - p(0) - \int_0^t \big(\tau + C^\top(q,\dot q)\,\dot q
           - g(q) + r\big)\,ds\Big)

obeys ṙ = K_O (τ_ext − r): each r_i follows τ_ext,i through a first-order low-pass of
bandwidth K_O,i [1/s] (time constant 1/K_O,i), from r(0) = 0 at rest or in motion.

**Two bandwidths.** The same mean external torque over each sample interval also feeds a
second, faster low-pass, r_E with K_E (``estimate_gain``, default 800/s: 1.25 ms): the
detector wants r, quiet enough for thresholds a few noise levels up (its 1/K_O = 20 ms
lag costs a few ms of detection delay); an estimate of a contact's force wants r_E, which
follows a touch that lasts tens of milliseconds (r reaches 1 − e^{−1} of a step only
after 1/K_O) at the price of more noise (σ_τ √(K_E Δt / 2) against σ_τ √(K_O Δt / 2)).
Measured on the paper's task (σ 0.1 / 0.05 N·m, the estimate against MuJoCo's lateral force,
the share of contact steps within 20 % + 1 N): with r, 57 % of a stalled joint's 14 ms touch;
with r_E at K_E = 500, 700, 850 and 1000/s, 93, 100, 100, 100 % there, and 100, 100, 100,
99.9 % of 6 s of pressing on the rim detect-only (the misses: low forces at impacts).

**Measured joints.** Row i of ṗ = τ + Cᵀq̇ − g + τ_ext contains τ_i alone, so the rows of
the joints that carry a torque sensor need only those joints' torques: the observer runs
on the *full* model (M, C and g of every joint, the measured positions and speeds of
every joint, the flipper height and the chassis joints included) and computes the rows
of the measured joints only. That is exact, not an approximation: the unmeasured
joints' torques (the flipper drives', unknown) would enter only their own rows, which
are not computed. Restricting the model to the arm instead (the platform's joints taken
as locked) would not be: a flipper motion accelerates the arm's base, and the inertial
torque it causes in the arm would show as an external one. (A contact's torque then
appears on the measured rows as J_Sᵀ f, with J_S the contact Jacobian's measured columns:
:mod:`cjik.sensing.force`.)

**Discrete time** (sample period Δt, samples k = 0, 1, …). τ_k is the torque held over
(t_{k−1}, t_k] — the reading that comes with (q_k, q̇_k); a drive's torque is held
between its samples, and a simulator's step applies the torque of its start state
(:mod:`cjik.sim.torques`). β = Cᵀq̇ − g is integrated over the interval by the
trapezoidal rule (``rule="trapezoid"``, the default: second order for a robot that moves
continuously between samples) or at the interval's start (``rule="euler"``: the
semi-implicit Euler step MuJoCo takes, which evaluates the bias forces at the step's
start state):

.. math::  \Delta_k = p_k - p_{k-1} - \Delta t\,\big(\tau_k + \bar\beta_k\big),\quad
           \bar\beta_k = \tfrac12(\beta_{k-1} + \beta_k)\ \text{or}\ \beta_{k-1},\qquad
           r_k = a\,r_{k-1} + (1 - a)\,\Delta_k / \Delta t,\quad a = e^{-K_O \Delta t}

with r_0 = 0; Δ_k / Δt is the mean external torque over the interval. Written as the
integral above: r_k = K_d (p_k − p_0 − Σ_{j=1..k} Δt (τ_j + β̄_j + r_{j−1})) with the
discrete gain K_d = (1 − e^{−K_O Δt}) / Δt (→ K_O for K_O Δt → 0). With K_d instead of
K_O the response to a step of τ_ext is exactly 1 − e^{−K_O t} at the samples, for any
K_O Δt (forward Euler's (1 − K_O Δt)^k would oscillate past K_O Δt = 1).

Measured in free motion at Δt = 1 ms (tests/test_sensing.py): on an arm integrated in
continuous time (RK4, Pinocchio; torques up to 16 N·m, speeds up to 1 rad/s), |r| ≤
1.2e-5 N·m with the trapezoid, 2.4e-3 N·m with the Euler rule; on MuJoCo's scene (the paper's task) 4.7e-4 N·m with the trapezoid,
4.4e-6 N·m with the Euler rule once the start transient (≤ 4.2e-4 N·m) has passed —
both far below a Gen3 torque sensor's noise.

**Inertia.** The armature (the reflected rotor inertia, MJCF ``armature``, Pinocchio
``model.armature``) sits on the motor's side of a joint torque sensor: by default it is
left out of M (``armature=False``: τ is a joint torque sensor's reading, as the Gen3's).
``armature=True`` keeps it, for a τ that is the motor's torque (current × torque
constant × gear ratio).

Units: τ, r in N·m for revolute joints (N for prismatic), K_O in 1/s, Δt in s.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from cjik.exceptions import InvalidInputError
from cjik.model.robot import Robot
from cjik.sensing.joints import measured_joints, per_joint
from cjik.validation import as_period, as_positive, as_vector

#: the integration rules of β = Cᵀq̇ − g over a sample interval (module docstring)
RULES = ("trapezoid", "euler")


class MomentumObserver:
    """Generalised-momentum observer of the external joint torques (module docstring).

    Args:
        robot: the robot model (the full chain: every joint's position and speed is used).
        gain: K_O [1/s], one value or one per measured joint, each > 0.
        dt: sample period Δt [s].
        joints: the joints whose torques are measured, by name or velocity index
            (default: the arm's revolute joints ``joint_1`` … ``joint_7``).
        armature: include the model's armature in M (True: τ is the motor's torque;
            False, the default: a joint torque sensor's reading).
        rule: how β = Cᵀq̇ − g is integrated over a sample interval: "trapezoid"
            (default) or "euler" (at the interval's start; module docstring).
        estimate_gain: K_E [1/s] of the faster residual r_E (module docstring).

    Attributes:
        joints: the measured joints' names; index: their velocity indices.
        gain: K_O per measured joint [1/s]; discrete_gain: K_d = (1 − e^{−K_O Δt}) / Δt.
        residual: the last r (read-only copy), zeros before the first update;
        fast_residual: the last r_E.
        samples: updates since the last :meth:`reset`.
    """

    def __init__(
        self,
        robot: Robot,
        gain: float | npt.ArrayLike,
        dt: float,
        joints: Sequence[str | int] | None = None,
        *,
        armature: bool = False,
        rule: str = "trapezoid",
        estimate_gain: float = 800.0,
    ) -> None:
        self.robot = robot
        self.joints, self.index = measured_joints(robot, joints)
        self.gain = per_joint(gain, len(self.joints), "observer gain", bound="positive")
        self.dt = as_period(dt, "observer dt")
        self.decay = np.exp(-self.gain * self.dt)  # a = e^{-K_O Δt}
        self.estimate_gain = as_positive(estimate_gain, "observer estimate_gain")
        self._fast_decay = float(np.exp(-self.estimate_gain * self.dt))
        self.discrete_gain = -np.expm1(-self.gain * self.dt) / self.dt
        self.armature = bool(armature)
        if rule not in RULES:
            raise InvalidInputError(f"rule must be one of {', '.join(RULES)}, got {rule!r}")
        self.rule = rule
        self._weight = 0.5 if rule == "trapezoid" else 0.0  # β's weight at the interval's end
        self._model = robot.model.copy()
        if not self.armature:
            self._model.armature[:] = 0.0
        self._data = self._model.createData()
        self._p: np.ndarray | None = None
        self._beta: np.ndarray | None = None
        self._r = np.zeros(len(self.joints))
        self._fast = np.zeros(len(self.joints))
        self.samples = 0

    # -- the model's terms ---------------------------------------------------------------
    def mass_matrix(self, q: npt.ArrayLike) -> np.ndarray:
        """M(q) (nv, nv), symmetric, the armature as chosen (``pinocchio.crba``)."""
        q = self.robot.check_q(q)
        M = pin.crba(self._model, self._data, q)
        return np.triu(M) + np.triu(M, 1).T

    def terms(self, q: npt.ArrayLike, qdot: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """(p_S, β_S): the measured rows of p = M q̇ and of β = Cᵀ(q, q̇) q̇ − g(q)."""
        q = self.robot.check_q(q)
        qdot = as_vector(qdot, self.robot.nv, "qdot")
        M = self.mass_matrix(q)
        C = pin.computeCoriolisMatrix(self._model, self._data, q, qdot)
        g = pin.computeGeneralizedGravity(self._model, self._data, q)
        S = self.index
        return M[S] @ qdot, C[:, S].T @ qdot - g[S]

    # -- the observer ----------------------------------------------------------------------
    def reset(
        self, q: npt.ArrayLike, qdot: npt.ArrayLike, residual: npt.ArrayLike | None = None
    ) -> None:
        """Start at (q, q̇) with r = 0 (p(0) = M(q) q̇: the arm may be moving), or with
        r = ``residual`` (a known free-motion offset: no start transient towards it)."""
        self._p, self._beta = self.terms(q, qdot)
        m = len(self.joints)
        self._r = np.zeros(m) if residual is None else as_vector(residual, m, "residual").copy()
        self._fast = self._r.copy()
        self.samples = 0

    def update(self, q: npt.ArrayLike, qdot: npt.ArrayLike, tau: npt.ArrayLike) -> np.ndarray:
        """r_k from the sample (q_k, q̇_k) and the measured joints' torque τ_k over the
        interval that ends at it [N·m]; returns r_k (one entry per measured joint).

        Raises:
            InvalidInputError: non-finite or wrongly shaped q, q̇, τ; no :meth:`reset` yet.
        """
        if self._p is None or self._beta is None:
            raise InvalidInputError("call MomentumObserver.reset(q, qdot) before update()")
        tau = as_vector(tau, len(self.joints), "tau (the measured joints' torques)")
        p, beta = self.terms(q, qdot)
        w = self._weight
        held = (1.0 - w) * self._beta + w * beta  # β over the interval
        mean_external = (p - self._p) / self.dt - tau - held  # Δ_k / Δt
        self._r = self.decay * self._r + (1.0 - self.decay) * mean_external
        a = self._fast_decay
        self._fast = a * self._fast + (1.0 - a) * mean_external
        self._p, self._beta = p, beta
        self.samples += 1
        return self._r.copy()

    @property
    def residual(self) -> np.ndarray:
        return self._r.copy()

    @property
    def fast_residual(self) -> np.ndarray:
        """r_E: the mean external torque low-passed with K_E (module docstring)."""
        return self._fast.copy()

    def __repr__(self) -> str:
        gains = np.unique(self.gain)
        shown = f"{gains[0]:g}" if gains.size == 1 else str(self.gain.tolist())
        return f"MomentumObserver({len(self.joints)} joints, K_O={shown}/s, dt={self.dt:g} s)"
