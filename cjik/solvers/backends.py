"""QP backends of the QP solver: which are usable, and the settings cjik gives them.

DAQP, the default, is a core dependency and is called directly
(:class:`cjik.solvers.qp.QPSolver` ``direct=True``). Every other backend is reached through
qpsolvers (``solve_problem(Problem(...), solver=name)``), which is imported only when such
a backend is asked for (the ``[backends]`` extra installs qpsolvers, OSQP, ProxSuite and
quadprog). Backend
tolerances must not leak into the insertion constraint or the speed bounds
(DESIGN.md, "QP tolerances leak into the constraint"): at their default settings
ProxSuite and OSQP stop at 1e-3..1e-5 and DAQP accepts a bound violated by up to
1e-6, so each known backend gets tight settings here, and the QP solver checks (and
if need be corrects) every result anyway.

Measured on the shipped robot (``rosi_gen3``: 8 joints, 2 constraint rows; median over
200 random postures × 3, small and large commands, ``discrete=False``, on a 2-core VM:
indicative), time of the backend call alone / of the whole ``solve``:

=============  ==========  ==========  ==============================================
backend        call [µs]   solve [µs]  returned θ̇ (raw backend excess, equality res.)
=============  ==========  ==========  ==============================================
daqp (direct)  15          173         exact (6e-14, 1e-15)
daqp           41-44       210         exact (6e-14, 1e-15)
quadprog       58-61       222         exact (3e-14, 2e-15)
proxqp         69-129      270-322     1e-7 rel. at cond(J_r) < 100 (9e-12, 1e-11)
osqp           ~1030       ~1270       1e-7 rel. at cond(J_r) < 100 (9e-12, 1e-11)
=============  ==========  ==========  ==============================================

(the constrained-Jacobian solver takes about 183 µs). DAQP is the default: exact first,
then fastest.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType, ModuleType
from typing import NamedTuple

from cjik.exceptions import BackendNotFound


class BackendSpec(NamedTuple):
    """What cjik knows about a QP backend.

    Attributes:
        name: the qpsolvers name.
        method: the algorithm, for the docs.
        exact: True for active-set methods, whose solution is exact to round-off
            (no stopping tolerance leaks into the result).
        settings: keyword settings cjik passes to the backend (tight tolerances).
    """

    name: str
    method: str
    exact: bool
    settings: Mapping[str, object]


def _spec(name: str, method: str, exact: bool, **settings: object) -> BackendSpec:
    return BackendSpec(name, method, exact, MappingProxyType(dict(settings)))


#: Backends cjik has tuned and tested, in order of preference (exact first, then fast).
KNOWN_BACKENDS: Mapping[str, BackendSpec] = MappingProxyType(
    {
        # primal_tol is the largest constraint violation DAQP accepts (default 1e-6).
        "daqp": _spec("daqp", "dual active set", True, primal_tol=1e-12),
        "quadprog": _spec("quadprog", "dual active set (Goldfarb-Idnani)", True),
        # eps_rel = 0: stop on absolute residuals only (our speeds are O(1) rad/s); at
        # eps_abs 1e-10 ProxQP left 1e-10 of bound excess and 2e-4 relative error in θ̇
        # at ill-conditioned J_r, at 1e-11 ten times less for about the same time.
        "proxqp": _spec(
            "proxqp",
            "proximal augmented Lagrangian",
            False,
            backend="dense",
            eps_abs=1e-11,
            eps_rel=0.0,
            max_iter=1000,
        ),
        # No polishing: OSQP 1.x prints "Polishing not needed" on every solve with no
        # active bound whatever `verbose` says (osqp/osqp#785).
        "osqp": _spec(
            "osqp",
            "ADMM (operator splitting)",
            False,
            eps_abs=1e-11,
            eps_rel=0.0,
            polishing=False,
            max_iter=20000,
        ),
    }
)

DEFAULT_BACKEND = "daqp"

INSTALL_HINT = (
    'Install the other backends with `pip install "cjik[backends]"` '
    "(qpsolvers with OSQP, ProxSuite and quadprog), or one with `pip install qpsolvers[<name>]`"
)


def qpsolvers_module() -> ModuleType | None:
    """The qpsolvers package, imported on first use; None when it is not installed."""
    try:
        import qpsolvers
    except ImportError:
        return None
    return qpsolvers


def available_backends() -> tuple[str, ...]:
    """Names of the usable QP backends: cjik's tuned ones first, then other installed ones.

    DAQP (a core dependency) is always usable; another backend is usable when qpsolvers
    is installed and finds it. Those cjik has not tuned (not in :data:`KNOWN_BACKENDS`)
    run with their own default settings; the QP solver still checks and corrects their
    results.
    """
    qpsolvers = qpsolvers_module()
    installed = {DEFAULT_BACKEND} | set(() if qpsolvers is None else qpsolvers.available_solvers)
    known = [name for name in KNOWN_BACKENDS if name in installed]
    return tuple(known + sorted(name for name in installed if name not in KNOWN_BACKENDS))


def check_backend(name: object) -> str:
    """Return ``name`` if it is a usable backend, else raise :class:`cjik.BackendNotFound`.

    The message lists the available backends and how to install another.
    """
    if name == DEFAULT_BACKEND:  # called directly: no qpsolvers import on the default path
        return name
    available = available_backends()
    if not isinstance(name, str) or name not in available:
        raise BackendNotFound("QP backend", name, available, hint=INSTALL_HINT)
    return name


def backend_settings(name: str) -> dict[str, object]:
    """cjik's settings for backend ``name`` (empty for a backend it has not tuned)."""
    spec = KNOWN_BACKENDS.get(name)
    return dict(spec.settings) if spec is not None else {}


def is_exact(name: str) -> bool:
    """True for an active-set backend whose result is exact to round-off."""
    spec = KNOWN_BACKENDS.get(name)
    return spec is not None and spec.exact
