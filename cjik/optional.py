"""Optional dependencies: import one, or say which cjik extra installs it.

The core (model, constraints, control, limits, solvers, analysis) needs NumPy, Pinocchio
and DAQP only. Each higher layer checks its own packages when it is imported, so a
robot computer without a simulator gets one clear :class:`cjik.MissingExtraError`
instead of a traceback from deep inside a module.
"""

from __future__ import annotations

import importlib
from types import ModuleType

from cjik.exceptions import MissingExtraError


def require(package: str, extra: str, what: str) -> ModuleType:
    """``import package``, or raise MissingExtraError naming ``pip install "cjik[extra]"``.

    Args:
        package: the importable module name (``"mujoco"``, ``"qpsolvers"``).
        extra: the cjik extra that installs it (``"sim"``, ``"backends"``...).
        what: the part of cjik that needs it, for the message.
    """
    try:
        return importlib.import_module(package)
    except ImportError as exc:
        raise MissingExtraError(package, extra, what) from exc
