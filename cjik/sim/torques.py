r"""Simulated joint torque sensors: what the Gen3 reports, from MuJoCo's state after a step.

A Gen3 actuator carries a torque sensor between its gear and the next link: it reads
the torque the drive puts into the link, gravity included (the drive holds the arm up),
and not the torque the motor spends on its own rotor. In the simulated scene the drive
is a position servo with velocity feed-forward (``<joint>_pos``, ``<joint>_vel``, see
:mod:`cjik.sim.loop`) and gravity is compensated by body ``gravcomp``, which MuJoCo
applies as the passive force ``qfrc_gravcomp`` = g(q) — a stand-in for the drive's own
compensation, so part of the drive's torque. The reported torque of the step from t_k to
t_{k+1} (what :func:`joint_torques` returns after ``mj_step``) is therefore

.. math::  \tau_s = \tau_{act} + \tau_{passive} + h\,D\,\ddot q - B\,\ddot q

- τ_act = ``qfrc_actuator`` (the servos: k_p (q_ref − q_k) + k_v (θ̇ − q̇_k)) and
  τ_passive = ``qfrc_passive`` (gravity compensation, joint damping and springs: the
  drive's side; the shipped scene has no damping, springs or fluid forces, which would be
  counted here too), both evaluated by MuJoCo at the step's start state;
- h D q̈: the ``implicitfast`` integrator takes the velocity-dependent forces at the
  step's *end* velocity, (M − h D) q̈ = f with D = ∂(τ_act + τ_passive)/∂q̇ (``qDeriv``:
  −k_v for a velocity servo), so the torque the drive really applied over the step is
  f + h D q̈ (with the Euler integrator D is the joint damping alone, the part MuJoCo
  integrates implicitly);
- B q̈: B = ``dof_armature``, the reflected rotor inertia, on the motor's side of the sensor;
- q̈ = (q̇_{k+1} − q̇_k) / h, the step's acceleration, solved from MuJoCo's own
  (M − h D) q̈ = ``qfrc_smooth`` + ``qfrc_constraint`` (``data.qacc`` is the explicit one).

Contacts (``qfrc_constraint``) and ``qfrc_applied`` / ``xfrc_applied`` act on the links
directly: the sensor does not read them, they are the external torque an observer finds.
With that reading the links obey M_link(q_k) q̈ + C q̇_k + g(q_k) = τ_s + J_cᵀ f
exactly (M_link without the armature): checked against Pinocchio's ``rnea`` over the
paper's 40 s task to 1.7e-13 N·m, for torques up to 15 N·m (tests/test_sensing.py). The reading pairs with the state
*after* the step (``qpos``, ``qvel``): it is the torque held over the interval that ends
there, as :meth:`cjik.sensing.MomentumObserver.update` takes it.

:class:`TorqueSensors` adds what a real sensor adds — white noise σ, an offset and a
linear drift (seeded) — and :class:`TorqueLog` records the readings of a closed-loop run
(a :class:`cjik.sim.disturbances.Disturbance` whose ``stepped`` hook reads every physics
step), with the true external torque J_cᵀ f of the contacts beside them
(:func:`contact_joint_torques`). In kinematic mode there are no dynamics and no readings.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np
import numpy.typing as npt

from cjik.exceptions import InvalidInputError, ModelError
from cjik.sensing.joints import ARM_JOINT, per_joint
from cjik.sim.disturbances import Disturbance, Loop

_SUPPORTED = (int(mujoco.mjtIntegrator.mjINT_EULER), int(mujoco.mjtIntegrator.mjINT_IMPLICITFAST))


def sensed_dofs(
    model: mujoco.MjModel, joints: Sequence[str] | None = None
) -> tuple[tuple[str, ...], np.ndarray]:
    """(names, dof addresses) of the torque-sensed joints; default: the hinges ``joint_<k>``.

    Raises:
        ModelError: a name that is not a 1-DOF joint of the model, or no default joint.
    """
    if joints is None:
        joints = [
            model.joint(j).name
            for j in range(model.njnt)
            if int(model.jnt_type[j]) == int(mujoco.mjtJoint.mjJNT_HINGE)
            and ARM_JOINT.fullmatch(model.joint(j).name)
        ]
        if not joints:
            raise ModelError("the model has no hinge joint named joint_<k>; name the sensed joints")
    names, dofs = [], []
    for name in joints:
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, str(name))
        if jid < 0:
            raise ModelError(f"the model has no joint {name!r}")
        if int(model.jnt_type[jid]) not in (
            int(mujoco.mjtJoint.mjJNT_HINGE),
            int(mujoco.mjtJoint.mjJNT_SLIDE),
        ):
            raise ModelError(f"joint {name!r} is not a hinge or a slide (one torque per joint)")
        names.append(str(name))
        dofs.append(int(model.jnt_dofadr[jid]))
    if len(set(names)) != len(names):
        raise InvalidInputError(f"sensed joints are repeated: {names}")
    return tuple(names), np.array(dofs, dtype=int)


class _StepDynamics:
    """The step's acceleration and the implicit damping of one model (see the module)."""

    def __init__(self, model: mujoco.MjModel) -> None:
        integrator = int(model.opt.integrator)
        if integrator not in _SUPPORTED:
            name = mujoco.mjtIntegrator(integrator).name
            raise ModelError(
                f"joint torque sensing supports the Euler and implicitfast integrators, not {name}"
            )
        self.model = model
        self.implicit = integrator == int(mujoco.mjtIntegrator.mjINT_IMPLICITFAST)
        self.h = float(model.opt.timestep)
        nv = model.nv
        self._rows = np.repeat(np.arange(nv), model.D_rownnz)
        self._cols = np.array(model.D_colind, dtype=int)
        self._M = np.zeros((nv, nv))
        damper_off = model.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_DAMPER)
        eulerdamp_off = model.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP)
        self._euler_damping = (
            np.zeros(nv) if damper_off or eulerdamp_off else -np.array(model.dof_damping)
        )

    def damping(self, data: mujoco.MjData) -> np.ndarray:
        """D (nv, nv): the velocity derivative the integrator took implicitly."""
        nv = self.model.nv
        if self.implicit:
            D = np.zeros((nv, nv))
            D[self._rows, self._cols] = data.qDeriv
            return D
        return np.diag(self._euler_damping)

    def acceleration(self, data: mujoco.MjData, D: np.ndarray) -> np.ndarray:
        """The step's q̈ = (q̇_{k+1} − q̇_k) / h from (M − h D) q̈ = qfrc_smooth + qfrc_constraint."""
        mujoco.mj_fullM(self.model, data, self._M)  # M(q_k) with the armature
        force = data.qfrc_smooth + data.qfrc_constraint
        return np.linalg.solve(self._M - self.h * D, force)


def joint_torques(
    model: mujoco.MjModel, data: mujoco.MjData, joints: Sequence[str] | None = None
) -> np.ndarray:
    """The sensed joints' torque over the last physics step [N·m] (module docstring).

    Call it after ``mj_step``; ``joints``: names (default: the hinges ``joint_<k>``).
    For a reading every step, :class:`TorqueSensors` keeps the per-model work.
    """
    return TorqueSensors(model, joints).true_torques(data)


@dataclass(frozen=True)
class SensorOptions:
    """The simulated torque sensors' errors (a task file's ``[sensors]`` table).

    Attributes:
        torque_noise: σ [N·m], one value or one per sensed joint (≥ 0).
        torque_offset: a constant error [N·m], one value or one per joint.
        torque_drift: an error rate [N·m/s], one value or one per joint.
        seed: the noise's seed.
    """

    torque_noise: float | tuple[float, ...] = 0.0
    torque_offset: float | tuple[float, ...] = 0.0
    torque_drift: float | tuple[float, ...] = 0.0
    seed: int = 0

    def sensors(self, model: mujoco.MjModel, seed: int | None = None) -> TorqueSensors:
        """The sensors on the scene's model (``seed`` replaces this record's)."""
        return TorqueSensors(
            model, noise=self.torque_noise, offset=self.torque_offset,
            drift=self.torque_drift, seed=self.seed if seed is None else seed,
        )  # fmt: skip


class TorqueSensors:
    """The sensed joints' torques as a Gen3 reports them, with noise, offset and drift.

    The reading of the step that ended at t = ``data.time``:
    τ_meas = τ_s + offset + drift · t + σ ξ, ξ ~ N(0, 1) per joint and step (seeded).

    Args:
        model: the scene's model (Euler or implicitfast integrator).
        joints: the sensed joints' names (default: the hinges ``joint_<k>``: the Gen3's seven).
        noise: σ [N·m], one value or one per joint, ≥ 0.
        offset: constant error [N·m], one value or one per joint.
        drift: error rate [N·m/s], one value or one per joint.
        seed: seed of the noise (:meth:`reset` restarts the sequence).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        joints: Sequence[str] | None = None,
        *,
        noise: float | npt.ArrayLike = 0.0,
        offset: float | npt.ArrayLike = 0.0,
        drift: float | npt.ArrayLike = 0.0,
        seed: int = 0,
    ) -> None:
        self.model = model
        self.joints, self.dofs = sensed_dofs(model, joints)
        m = len(self.joints)
        self.noise = per_joint(noise, m, "torque noise", bound="nonnegative")
        self.offset = per_joint(offset, m, "torque offset")
        self.drift = per_joint(drift, m, "torque drift")
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self._dynamics = _StepDynamics(model)
        self._armature = np.array(model.dof_armature)[self.dofs]

    def reset(self) -> None:
        """Restart the noise sequence."""
        self.rng = np.random.default_rng(self.seed)

    def step_terms(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """(τ_s of the sensed joints, the step's q̈ of every dof) for the last step."""
        D = self._dynamics.damping(data)
        qacc = self._dynamics.acceleration(data, D)
        drive = data.qfrc_actuator + data.qfrc_passive + self._dynamics.h * (D @ qacc)
        S = self.dofs
        return drive[S] - self._armature * qacc[S], qacc

    def true_torques(self, data: mujoco.MjData) -> np.ndarray:
        """τ_s: the sensed joints' torques over the last step, without sensor errors [N·m]."""
        return self.step_terms(data)[0]

    def read(self, data: mujoco.MjData) -> np.ndarray:
        """τ_meas of the last step (noise drawn once per call) [N·m]."""
        tau = self.true_torques(data)
        return self.corrupt(tau, float(data.time))

    def corrupt(self, tau: np.ndarray, t: float) -> np.ndarray:
        """τ + offset + drift · t + σ ξ (one draw)."""
        noisy = tau + self.offset + self.drift * t
        if np.any(self.noise > 0):
            noisy = noisy + self.noise * self.rng.standard_normal(tau.shape)
        return noisy


def robot_bodies(model: mujoco.MjModel) -> np.ndarray:
    """Ids of the bodies a joint moves (the robot's links), as a boolean mask (nbody,)."""
    moving = np.zeros(model.nbody, dtype=bool)
    for b in range(1, model.nbody):
        p = b
        while p > 0 and not moving[b]:
            moving[b] = model.body_jntnum[p] > 0
            p = int(model.body_parentid[p])
    return moving


def contact_joint_torques(
    model: mujoco.MjModel, data: mujoco.MjData, bodies: np.ndarray | None = None
) -> tuple[np.ndarray, int]:
    r"""(Σ_c J_cᵀ [f_c; μ_c], number of contacts): the joint torque (nv,) of the contacts
    on the robot, from ``mj_contactForce`` over the last step.

    Each active contact's force (and torsional/rolling torque for condim > 3) is given in
    its frame (rows of ``contact.frame``: normal from geom1 to geom2, two tangents) and acts
    on geom2 as is and on geom1 reversed; it is mapped through the 6 × nv Jacobian
    (``mj_jac``) of the contact point on each touched body that is a robot link
    (``bodies``: a mask over the bodies, default :func:`robot_bodies`).
    """
    mask = robot_bodies(model) if bodies is None else np.asarray(bodies, dtype=bool)
    out = np.zeros(model.nv)
    jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    wrench = np.zeros(6)
    count = 0
    for i in range(data.ncon):
        contact = data.contact[i]
        if contact.efc_address < 0:  # excluded or inactive: no force
            continue
        b1 = int(model.geom_bodyid[contact.geom1])
        b2 = int(model.geom_bodyid[contact.geom2])
        if not (mask[b1] or mask[b2]):
            continue
        mujoco.mj_contactForce(model, data, i, wrench)
        frame = np.asarray(contact.frame).reshape(3, 3)  # rows: normal, tangent 1, tangent 2
        force, torque = frame.T @ wrench[:3], frame.T @ wrench[3:]
        for body, sign in ((b2, 1.0), (b1, -1.0)):
            if not mask[body]:
                continue
            mujoco.mj_jac(model, data, jacp, jacr, contact.pos, body)
            out += sign * (jacp.T @ force + jacr.T @ torque)
        count += 1
    return out, count


@dataclass
class TorqueRecord:
    """A run's readings, one row per physics step (the step that ended at ``t``).

    Attributes:
        t: end time of each step [s] (N,).
        q, qdot: the robot's positions and speeds at t (N, nv).
        tau: the sensed joints' readings, with the sensor errors (N, m) [N·m].
        tau_true: the same without them (N, m).
        external: J_cᵀ f of the contacts over the step, at the sensed joints (N, m).
        contacts: the number of robot contacts over the step (N,).
        joints: the sensed joints' names.
    """

    t: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    tau: np.ndarray
    tau_true: np.ndarray
    external: np.ndarray
    contacts: np.ndarray
    joints: tuple[str, ...]


class TorqueLog(Disturbance):
    """Records the torque sensors' readings of every physics step of a closed-loop run.

    Give it to the loop as a disturbance (``Faults(extra=(log,))`` for
    :func:`cjik.experiments.build.build_loop`); it changes nothing the loop does. The robot's
    joints are the scene's first nv (``Scene.qpos_index``, checked by ``build_scene``).

    Args:
        sensors: the torque sensors (their model is the scene's).
        robot_dofs: how many leading dofs are the robot's (default: every dof).
        external: also record the contacts' J_cᵀ f (one ``mj_contactForce`` and ``mj_jac``
            per contact and step).
    """

    def __init__(
        self, sensors: TorqueSensors, robot_dofs: int | None = None, *, external: bool = True
    ) -> None:
        self.sensors = sensors
        self.nv = sensors.model.nv if robot_dofs is None else int(robot_dofs)
        self.external = bool(external)
        self._bodies = robot_bodies(sensors.model)
        self._rows: list[tuple] = []

    def reset(self, loop: Loop) -> None:
        options = getattr(loop, "options", None)
        if getattr(options, "mode", "physics") != "physics":
            raise InvalidInputError("torque sensors need the physics mode (kinematic: no dynamics)")
        self.sensors.reset()
        self._rows = []

    def stepped(self, data: mujoco.MjData) -> None:
        sensors = self.sensors
        tau_true = sensors.true_torques(data)
        tau = sensors.corrupt(tau_true, float(data.time))
        if self.external:
            ext, count = contact_joint_torques(sensors.model, data, self._bodies)
            ext = ext[sensors.dofs]
        else:
            ext, count = np.full(len(sensors.dofs), np.nan), -1
        n = self.nv
        self._rows.append(
            (
                float(data.time),
                data.qpos[:n].copy(),
                data.qvel[:n].copy(),
                tau,
                tau_true,
                ext,
                count,
            )
        )

    def record(self) -> TorqueRecord:
        """The readings so far as arrays."""
        m, n = len(self.sensors.dofs), self.nv
        if not self._rows:
            empty = np.zeros((0, m))
            return TorqueRecord(
                np.zeros(0), np.zeros((0, n)), np.zeros((0, n)), empty, empty, empty,
                np.zeros(0, dtype=int), self.sensors.joints,
            )  # fmt: skip
        t, q, qdot, tau, tau_true, ext, count = (np.array(x) for x in zip(*self._rows, strict=True))
        return TorqueRecord(t, q, qdot, tau, tau_true, ext, count.astype(int), self.sensors.joints)
