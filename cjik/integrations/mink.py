r"""mink adapter: cjik's insertion constraint (and cjik's QP objective) as mink tasks and limits.

mink 1.3 (``mink.solve_ik``) solves for the displacement Δq = θ̇ dt

.. math::
    \min_{\Delta q}\ \tfrac12 \sum_i \|c_i \odot (J_i \Delta q + \alpha_i e_i)\|^2
        + \tfrac12 \mu \|\Delta q\|^2
    \quad\text{s.t.}\quad G \Delta q \le h,\qquad J_c \Delta q = -\alpha_c e_c

(tasks i with cost c_i and gain α_i, damping μ, limits G, h, constraint tasks c).

- :class:`InsertionTask`: e = c(q), the insertion constraint's error, and J = A(q), the
  Jacobian cjik's solvers hold (:meth:`cjik.InsertionConstraint.jacobian`; it is ∂c/∂q
  while F_r is at the opening, and always for an OpeningConstraint, DESIGN trap 4). As a
  constraint, A Δq = −α c is A θ̇ = −(α/dt) c: **gain α = drift_gain · dt** (cjik's k in
  [1/s]); mink wants α ∈ [0, 1], i.e. k ≤ 1/dt (α = 1 is dead-beat).
- :class:`TwistTask`: e = −ū dt and J = J_e, the world-aligned end-effector Jacobian
  (cjik's ū convention; mink's FrameTask uses a body-frame SE(3) log error instead),
  cost √w: ½‖√w ⊙ (J_e Δq − ū dt)‖² = dt² · ½‖W^{1/2}(J_e θ̇ − ū)‖², cjik's QP
  objective times dt², and ½ μ‖Δq‖² = dt² · ½ μ‖θ̇‖²: **mink's damping μ = cjik's λ**.
- :class:`StepBoundsLimit`: cjik's step bounds (:func:`cjik.limits.step_bounds`) times
  dt, including the flipper's bound (the height change 45 °/s can make over dt from the
  current angle), which mink's VelocityLimit (constant limits) cannot express;
  :class:`FlipperSpeedLimit` is that bound alone, to combine with mink's VelocityLimit
  and ConfigurationLimit.

Usage, the whole setup (the robot's MJCF loaded into MuJoCo for mink, cjik's robot and
constraint for the tasks; 1 s of 1 cm/s along world x, the opening held)::

    import mink
    import mujoco
    import pinocchio as pin

    import cjik
    from cjik.integrations.mink import InsertionTask, StepBoundsLimit, TwistTask

    robot = cjik.load_robot("rosi_gen3")
    model = mujoco.MjModel.from_xml_path(str(robot.mjcf_path))  # the same MJCF, in MuJoCo
    configuration = mink.Configuration(model, robot.q_home)  # the model's qpos: here cjik's q

    dt, k, damping = 1 / 40, 10.0, 1e-10  # step [s], cjik's drift_gain k [1/s] and λ
    constraint = cjik.InsertionConstraint(robot)  # engaged (opening placed) at the first solve
    insertion = InsertionTask(constraint, gain=k * dt)  # A Δq = −k dt c: A θ̇ = −k c
    twist = TwistTask(robot)  # cjik's QP objective ½‖J_e θ̇ − ū‖²
    limits = [StepBoundsLimit(robot)]  # speed limits (flipper 45 °/s) and ranges over dt
    law = cjik.PoseLaw(kp=5.0, ko=5.0)

    start = robot.ee_pose(robot.q_home)
    for i in range(1, 41):
        q = configuration.q.copy()
        target = pin.SE3(start.rotation, start.translation + [0.01 * i * dt, 0.0, 0.0])
        twist.set_twist(law(robot.ee_pose(q), target, [0.01, 0.0, 0.0]), dt)
        qdot = mink.solve_ik(
            configuration, [twist, insertion], dt, "daqp", damping=damping,
            limits=limits, constraints=[insertion], primal_tol=1e-12,
        )
        configuration.integrate_inplace(qdot, dt)

Each step ``mink.solve_ik`` returns θ̇ = Δq/dt; it poses the problem of
``make_solver("qp", robot, constraint, drift_gain=k, damping=λ, discrete=False)`` (mink
has no discrete-time correction) and gives its θ̇. Listing ``insertion`` among the tasks
as well adds ½‖A Δq + α c‖², which is zero wherever the constraint holds: the optimum is
unchanged, but the Hessian becomes positive definite (cjik's QP adds the same ρ term).
Without it the Hessian's condition number is about 1/λ, and through qpsolvers 4.13
(which leaves the lower bound of DAQP's equality rows at −1e30) DAQP reported 5 of 300
feasible steps infeasible (``NoSolutionFound``); with it, none. mink passes solver
settings through; its tolerances act on Δq, so they are dt times looser on θ̇: give
tight ones (DAQP's ``primal_tol`` defaults to 1e-6).

The tasks read q from the mink Configuration by joint name, so the MuJoCo model may
hold more than the robot (a scene) if every robot joint is in it and the robot's base
is fixed in its world; ū and the opening are in the robot's base frame (cjik's world).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from cjik.constraints.insertion import InsertionConstraint
from cjik.exceptions import InvalidInputError, SolverError
from cjik.limits import step_bounds
from cjik.model.robot import Robot
from cjik.optional import require
from cjik.validation import as_positive, as_vector

mink = require("mink", "mink", "cjik.integrations.mink")  # (this module shares mink's name)
mujoco = require("mujoco", "mink", "cjik.integrations.mink")

_ONE_DOF = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))


class _JointMap:
    """Where the cjik robot's joints sit in a MuJoCo model (matched by name)."""

    def __init__(self, robot: Robot) -> None:
        self.robot = robot
        self._model: mujoco.MjModel | None = None
        self.qpos = np.zeros(0, dtype=int)
        self.dofs = np.zeros(0, dtype=int)

    def _bind(self, model: mujoco.MjModel) -> None:
        names = [model.joint(i).name for i in range(model.njnt)]
        missing = [j for j in self.robot.joint_names if j not in names]
        if missing:
            raise InvalidInputError(
                f"the mink model lacks the robot's joints {missing} (build the Configuration "
                f"from {self.robot.mjcf_path.name} or from a scene that includes it)"
            )
        ids = [model.joint(j).id for j in self.robot.joint_names]
        if any(int(model.jnt_type[i]) not in _ONE_DOF for i in ids):
            raise InvalidInputError(
                "the robot's joints must be hinge or slide joints in the mink model"
            )
        self.qpos = np.array([model.jnt_qposadr[i] for i in ids], dtype=int)
        self.dofs = np.array([model.jnt_dofadr[i] for i in ids], dtype=int)
        self._model = model

    def q(self, configuration: mink.Configuration) -> np.ndarray:
        """The robot's q (nv,) from the mink configuration."""
        if configuration.model is not self._model:
            self._bind(configuration.model)
        return configuration.q[self.qpos]

    def embed(self, rows: np.ndarray, nv: int) -> np.ndarray:
        """Rows over the robot's joints (k, robot.nv) as rows over the model's dofs (k, nv)."""
        out = np.zeros((rows.shape[0], nv))
        out[:, self.dofs] = rows
        return out


class InsertionTask(mink.Task):
    r"""cjik's insertion constraint as a mink task: e = c(q), J = A(q).

    Use it in ``mink.solve_ik(..., constraints=[InsertionTask(c, gain=k * dt)])`` for a hard
    A Δq = −gain · c, i.e. A θ̇ = −k c (cjik's drift feedback, DESIGN trap 3); as a soft
    task (``tasks=[...]``) its ``cost`` weighs it.

    Args:
        constraint: the cjik constraint (engaged at the first evaluation if needed,
            as cjik's solvers do).
        gain: α = drift_gain · dt ∈ [0, 1] (0: the paper's velocity-only constraint).
        cost: weight of the rows when used as a soft task [1/m].
        lm_damping: mink's Levenberg-Marquardt term for a soft task.

    Raises:
        InvalidInputError: gain outside [0, 1], cost < 0, or (at evaluation) a mink
            model without the robot's joints.
        SolverError: at evaluation, when the constraint cannot be held at q
            (:meth:`cjik.InsertionConstraint.problem`, e.g. the opening left the link of
            an :class:`cjik.constraints.opening.OpeningConstraint`); mink has no status to report it.
    """

    def __init__(
        self,
        constraint: InsertionConstraint,
        gain: float = 1.0,
        cost: float = 1.0,
        lm_damping: float = 0.0,
    ) -> None:
        if not isinstance(constraint, InsertionConstraint):
            raise InvalidInputError(
                f"constraint must be a cjik.InsertionConstraint, got {type(constraint).__name__}"
            )
        gain = as_positive(gain, "gain", allow_zero=True)
        if gain > 1.0:
            raise InvalidInputError(
                f"gain = drift_gain * dt must be in [0, 1] (mink), got {gain:g}: "
                "lower drift_gain or dt"
            )
        cost = as_positive(cost, "cost", allow_zero=True)
        super().__init__(cost=np.full(constraint.r, cost), gain=gain, lm_damping=lm_damping)
        self.constraint = constraint
        self._map = _JointMap(constraint.robot)
        self._data = constraint.robot.model.createData()
        self._at: bytes | None = None  # the q the kinematics in _data were computed at

    @classmethod
    def from_drift_gain(
        cls, constraint: InsertionConstraint, drift_gain: float, dt: float, **kwargs: float
    ) -> InsertionTask:
        """The task with gain = drift_gain · dt: cjik's A θ̇ = −k c for a step of dt [s]."""
        k = as_positive(drift_gain, "drift_gain", allow_zero=True)
        return cls(constraint, gain=k * as_positive(dt, "dt"), **kwargs)

    def _kinematics(self, configuration: mink.Configuration) -> pin.Data:
        """The kinematics at the configuration's q (computed once for the error and the
        Jacobian, which mink asks for one after the other at the same q)."""
        q = self._map.q(configuration)
        c = self.constraint
        if not c.engaged:
            c.engage(q)
        key = q.tobytes()
        if key != self._at:
            self._at = None
            c.robot.forward(q, self._data)
            self._at = key
        problem = c.problem(data=self._data)
        if problem is not None:
            raise SolverError(f"InsertionTask: {problem}")
        return self._data

    def compute_error(self, configuration: mink.Configuration) -> np.ndarray:
        """c(q) (r,): for "xy", the lateral offset of the opening from the link axis [m]."""
        return self.constraint.error(data=self._kinematics(configuration))

    def compute_jacobian(self, configuration: mink.Configuration) -> np.ndarray:
        """A(q) (r, nv) over the mink model's dofs (zero outside the robot's joints)."""
        A = self.constraint.jacobian(data=self._kinematics(configuration))
        return self._map.embed(A, configuration.model.nv)


class TwistTask(mink.Task):
    r"""Track a world-aligned end-effector twist ū = [v; ω] as cjik's QP does.

    .. math:: \tfrac12 \|\sqrt{w} \odot (J_e \Delta q - \bar u\, dt)\|^2
              = dt^2 \cdot \tfrac12 \|W^{1/2}(J_e \dot\theta - \bar u)\|^2

    with J_e the end-effector Jacobian in LOCAL_WORLD_ALIGNED (Pinocchio; MuJoCo's
    ``mj_jacSite``): e = −ū dt, gain 1, cost √w. Call :meth:`set_twist` every step.

    Args:
        robot: the cjik robot (its end-effector site).
        weights: per-axis weights w (6,) > 0, as the QP solver's ``weights`` (default ones).
        lm_damping: mink's Levenberg-Marquardt term (0 poses cjik's objective exactly).
    """

    def __init__(
        self, robot: Robot, weights: npt.ArrayLike | None = None, lm_damping: float = 0.0
    ) -> None:
        if not isinstance(robot, Robot):
            raise InvalidInputError(f"robot must be a cjik.Robot, got {type(robot).__name__}")
        w = np.ones(6) if weights is None else as_vector(weights, 6, "weights")
        if np.any(w <= 0.0):
            raise InvalidInputError(f"weights must be > 0, got {w.tolist()}")
        super().__init__(cost=np.sqrt(w), gain=1.0, lm_damping=lm_damping)
        self.robot = robot
        self._map = _JointMap(robot)
        self._data = robot.model.createData()
        self._error: np.ndarray | None = None

    def set_twist(self, twist: npt.ArrayLike, dt: float) -> TwistTask:
        """Command ū (6,) [m/s, rad/s] for a step of dt [s]; returns the task."""
        self._error = -as_vector(twist, 6, "twist") * as_positive(dt, "dt")
        return self

    def compute_error(self, configuration: mink.Configuration) -> np.ndarray:
        """e = −ū dt (6,) [m, rad]."""
        if self._error is None:
            raise InvalidInputError("TwistTask: call set_twist(twist, dt) before solving")
        return self._error.copy()

    def compute_jacobian(self, configuration: mink.Configuration) -> np.ndarray:
        """J_e(q) (6, nv), world-aligned, over the mink model's dofs."""
        robot = self.robot
        data = robot.forward(self._map.q(configuration), self._data)
        J = pin.getFrameJacobian(
            robot.model, data, robot.ee_frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        )
        return self._map.embed(J, configuration.model.nv)


class StepBoundsLimit(mink.Limit):
    r"""cjik's bounds for one step as a mink limit: lower · dt ≤ Δq ≤ upper · dt.

    (lower, upper) = :func:`cjik.limits.step_bounds`: joint speed limits, the flipper's
    height change at 45 °/s over the step (:meth:`cjik.Flipper.height_step_bounds`) and
    the joint ranges over the step; G is (2 nv_robot, nv), h (2 nv_robot,).
    """

    def __init__(self, robot: Robot) -> None:
        self.robot = robot
        self._map = _JointMap(robot)

    def compute_qp_inequalities(
        self, configuration: mink.Configuration, dt: float
    ) -> mink.Constraint:
        lower, upper = step_bounds(self.robot, self._map.q(configuration), dt)
        E = self._map.embed(np.eye(self.robot.nv), configuration.model.nv)
        return mink.Constraint(G=np.vstack([E, -E]), h=np.concatenate([upper * dt, -lower * dt]))


class FlipperSpeedLimit(mink.Limit):
    r"""The flipper's speed limit as a height bound over the step: lower · dt ≤ Δh ≤ upper · dt
    with (lower, upper) = :meth:`cjik.Flipper.height_step_bounds` (h, dt), the height
    changes α can make at α̇_max in dt inside [α_min, α_max] (not the instantaneous
    l_f sin α α̇_max of eq. 5, zero at α = 0).

    The bound depends on the current α = arccos(h / l_f), so mink's VelocityLimit
    (constant limits) cannot hold it; combine this with VelocityLimit for the arm
    joints and ConfigurationLimit for the ranges (together: :func:`cjik.limits.step_bounds`).
    """

    def __init__(self, robot: Robot) -> None:
        if robot.flipper is None or robot.flipper_index is None:
            raise InvalidInputError(f"robot {robot.name!r} has no flipper joint")
        self.robot = robot
        self.index: int = robot.flipper_index
        self._map = _JointMap(robot)
        self._G: np.ndarray | None = None

    def compute_qp_inequalities(
        self, configuration: mink.Configuration, dt: float
    ) -> mink.Constraint:
        h = float(self._map.q(configuration)[self.index])
        if self._G is None or self._G.shape[1] != configuration.model.nv:
            row = self._map.embed(np.eye(self.robot.nv)[[self.index]], configuration.model.nv)
            self._G = np.vstack([row, -row])
        # beyond the range's ends (servo overshoot) height_step_bounds takes the end's
        lower, upper = self.robot.flipper.height_step_bounds(h, dt)  # type: ignore[union-attr]
        return mink.Constraint(G=self._G, h=np.array([upper * dt, -lower * dt]))


__all__ = ["FlipperSpeedLimit", "InsertionTask", "StepBoundsLimit", "TwistTask"]
