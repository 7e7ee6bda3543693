"""Contact sensing from the joint torques (NumPy and Pinocchio only).

- :mod:`cjik.sensing.observer`: the generalised-momentum observer, r → τ_ext without
  joint accelerations, on the joints that carry torque sensors;
- :mod:`cjik.sensing.detector`: a contact detector on |r| with per-joint thresholds,
  hysteresis and offset removal, calibrated on a free-motion run;
- :mod:`cjik.sensing.force`: the lateral force on the inserted link at the opening,
  f = (J_pᵀ)^† r in the plate's plane;
- :mod:`cjik.sensing.contact`: the three at the sensor's rate, on the controller's plate
  and clearance model, and the thresholds' file;
- :mod:`cjik.sensing.reaction`: what a detection does — back off the rim and hold, or
  re-register the opening.

The simulated sensors (what a Gen3 reports, from MuJoCo's state) are
:mod:`cjik.sim.torques`.
"""

from __future__ import annotations

from cjik.sensing.contact import ContactSensing, SensingOptions, load_thresholds, save_thresholds
from cjik.sensing.detector import ContactDetector, Thresholds, calibrate
from cjik.sensing.force import LateralForce, LateralForceEstimator, plane_point, plate_frame
from cjik.sensing.joints import arm_joints, measured_joints
from cjik.sensing.observer import MomentumObserver
from cjik.sensing.reaction import ContactReaction, ReactionOptions

__all__ = [
    "ContactDetector",
    "ContactReaction",
    "ContactSensing",
    "LateralForce",
    "LateralForceEstimator",
    "MomentumObserver",
    "ReactionOptions",
    "SensingOptions",
    "Thresholds",
    "arm_joints",
    "calibrate",
    "load_thresholds",
    "measured_joints",
    "plane_point",
    "plate_frame",
    "save_thresholds",
]
