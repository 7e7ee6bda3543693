"""The run log of the closed loop: what was logged at each control instant, saved to and
read from a compressed ``.npz`` (no pickles)."""

from __future__ import annotations

from dataclasses import MISSING, dataclass, field
from pathlib import Path

import numpy as np

from cjik.exceptions import InvalidInputError

#: per-sample string arrays (saved as unicode)
_STRING_ARRAYS = ("status", "supervisor", "controller_state", "reaction_state")


@dataclass
class RunLog:
    """Everything logged at the control instants (N samples), enough to recompute every
    metric with MuJoCo alone (:func:`cjik.experiments.metrics.compute`; :meth:`save` / :meth:`load`).

    Arrays (joint order = ``joint_names``; world axes unless said):
        t (N,) [s]; q, qdot (N, nv): the true (MuJoCo) positions and speeds;
        q_measured (N, nv): what the controller read; qdot_cmd (N, nv): what the
        controller sent (the solver's output, or the supervisor's stop ramp);
        qdot_drive (N, nv): what reached the drives (after delay/drops/saturation);
        p_des (N, 3), R_des (N, 3, 3), twist_des (N, 6): the desired pose and twist
        (NaN where no solve ran); twist_cmd (N, 6): the pose law's ū; solve_time (N,)
        [s]; status (N,) str (a :class:`cjik.Status` value, "skipped" where no solve ran);
        constraint_residual (N,): the solver's velocity-level |A θ̇ + k c| [m/s];
        discrete_residual (N,): its predicted |c(q + θ̇T) − g| [m] (NaN where the
        discrete-time form is off or no solve ran); contact_steps (N,):
        physics steps with a robot–structure contact in the period after sample k;
        qdot_solver (N, nv): the solver's own output (qdot_cmd is what the controller
        sent: the same, unless the supervisor replaced it; NaN where no solve ran);
        believed_axis_distance (N,) [m]: the opening's distance from the link axis as
        the controller sees it (its measured q, its model, its believed opening);
        supervisor (N,) str: "ok", "warn" or "stop" per sample ("" without one);
        controller_state (N,) str: a teleoperation controller's state per sample
        (:class:`cjik.teleop.State` values; "" for a scripted run);
        model_clearance (N,) [m]: the true clearance as the controller's model sees it
        (:class:`cjik.constraints.clearance.Clearance` at the measured q, around the
        believed opening; NaN where it was not computed); contact_force (N,) [N]: the
        largest sum of the robot–structure contacts' normal forces over the physics steps
        of the period after sample k; contact_run (N,): the longest run of consecutive
        physics steps in contact reached during that period (a run that goes on from the
        period before counts from its start); height_read (N,) [m]: the platform's
        height as the flipper encoders read it, l_f cos α (before a re-registration's
        height correction; NaN without a flipper): the flippers' own state.
    Contact sensing (``sensing``: it ran): sensing_contact (N,) bool: the detector's state
        at the sample; reaction_state (N,) str: the reaction's state
        (:data:`cjik.sensing.reaction.STATES`; "" without one); estimated_force (N, 3) [N]:
        the estimated lateral force at the opening while a contact is detected (NaN
        otherwise); opening_moved (N, 3) [m]: how far the reaction has moved the believed
        opening; detections (D,) [s]: when detections began (to the physics step);
        force_samples (M, 8): every physics step where MuJoCo or the detector saw a
        contact, [t, estimated lateral force (3), MuJoCo's lateral force on the robot
        (3), 1 if MuJoCo had a contact], world axes [N]; reaction_outcome: how the last
        re-registration ended (:attr:`cjik.sensing.ContactReaction.outcome`; "" without one).
    Supervisor: events (str per event, "t=… s (k=…) stop axis_distance: …"),
        stop_rule ("" when it never stopped), stop_time [s] (NaN when it never stopped).
    Metadata: scene (the simulated MJCF text), ee_site, insertion_body,
        insertion_point (body frame) and insertion_rotation of F_r at t = 0 (the
        material point the paper's Fig. 8 follows), opening_centre (world),
        velocity_limits, flipper_length/flipper_speed_limit/flipper_index, solver,
        task, mode, rate [Hz], timestep [s]; faults (a description of the injected
        faults, "" for none).

    Fields with defaults may be missing from logs written before they existed.
    """

    t: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    q_measured: np.ndarray
    qdot_cmd: np.ndarray
    qdot_drive: np.ndarray
    p_des: np.ndarray
    R_des: np.ndarray
    twist_des: np.ndarray
    twist_cmd: np.ndarray
    solve_time: np.ndarray
    status: np.ndarray
    constraint_residual: np.ndarray
    contact_steps: np.ndarray
    scene: str
    joint_names: tuple[str, ...]
    ee_site: str
    insertion_body: str
    insertion_point: np.ndarray
    insertion_rotation: np.ndarray
    opening_centre: np.ndarray
    velocity_limits: np.ndarray
    flipper_index: int
    flipper_length: float
    flipper_speed_limit: float
    solver: str
    task: str
    mode: str
    rate: float
    timestep: float
    qdot_solver: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    believed_axis_distance: np.ndarray = field(default_factory=lambda: np.zeros(0))
    discrete_residual: np.ndarray = field(default_factory=lambda: np.zeros(0))
    controller_state: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=str))
    supervisor: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=str))
    model_clearance: np.ndarray = field(default_factory=lambda: np.zeros(0))
    contact_force: np.ndarray = field(default_factory=lambda: np.zeros(0))
    contact_run: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    events: tuple[str, ...] = ()
    stop_rule: str = ""
    stop_time: float = float("nan")
    faults: str = ""
    sensing: bool = False
    sensing_contact: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    reaction_state: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=str))
    estimated_force: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    opening_moved: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    detections: np.ndarray = field(default_factory=lambda: np.zeros(0))
    force_samples: np.ndarray = field(default_factory=lambda: np.zeros((0, 8)))
    reaction_outcome: str = ""
    height_read: np.ndarray = field(default_factory=lambda: np.zeros(0))

    _STRINGS = (
        "scene",
        "ee_site",
        "insertion_body",
        "solver",
        "task",
        "mode",
        "stop_rule",
        "faults",
        "reaction_outcome",
    )
    _SCALARS = (
        "flipper_index",
        "flipper_length",
        "flipper_speed_limit",
        "rate",
        "timestep",
        "stop_time",
        "sensing",
    )
    _TUPLES = ("joint_names", "events")

    def save(self, path: str | Path) -> Path:
        """Write a compressed ``.npz`` (no pickles: strings are unicode arrays)."""
        arrays: dict[str, np.ndarray] = {}
        for name, value in vars(self).items():
            if name in self._TUPLES:
                arrays[name] = np.array(value, dtype=str)
            elif name in self._STRINGS or name in _STRING_ARRAYS:
                arrays[name] = np.asarray(value, dtype=str)
            else:
                arrays[name] = np.asarray(value)
        path = Path(path)
        np.savez_compressed(path, **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path) -> RunLog:
        """Read a log written by :meth:`save`."""
        try:
            with np.load(path, allow_pickle=False) as npz:
                values = {k: npz[k] for k in npz.files}
        except (OSError, ValueError) as exc:
            raise InvalidInputError(f"cannot read run log {path}: {exc}") from exc
        fields = cls.__dataclass_fields__
        required = [
            n for n, f in fields.items() if f.default is MISSING and f.default_factory is MISSING
        ]
        missing = [name for name in required if name not in values]
        if missing:
            raise InvalidInputError(f"{path} is not a cjik run log (missing {', '.join(missing)})")
        kwargs: dict[str, object] = {}
        for name in fields:
            if name not in values:  # an older log: the field's default
                continue
            value = values[name]
            if name in cls._STRINGS:
                kwargs[name] = str(value)
            elif name in cls._TUPLES:
                kwargs[name] = tuple(str(v) for v in value)
            elif name == "flipper_index":
                kwargs[name] = int(value)
            elif name == "sensing":
                kwargs[name] = bool(value)
            elif name in cls._SCALARS:
                kwargs[name] = float(value)
            else:
                kwargs[name] = value
        return cls(**kwargs)  # type: ignore[arg-type]
