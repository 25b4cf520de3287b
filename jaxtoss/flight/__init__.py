"""Stage 1, free flight: the tossed objects, flight under quadratic drag, minimum-speed shooting.

Modules, one concept each: ``objects`` (``TossObject``: size, mass, drag; eta of Eq. 8),
``projectile`` (free flight, Eq. 6-8: landing point, flight time, ``fit_eta``), ``shooting``
(minimum-speed release velocities, Sec. 4.1.2, Eq. 12-13). Imports nothing of a later stage.
"""

from jaxtoss.flight import objects, projectile, shooting
from jaxtoss.flight.objects import OBJECTS, TossObject
from jaxtoss.flight.projectile import (
    FitResult,
    Landing,
    Trajectory,
    eta_of,
    fit_eta,
    landing,
    trajectory,
)
from jaxtoss.flight.shooting import (
    ShootingResult,
    ballistic_min_speed,
    min_speed_release,
    two_stage_release,
)

__all__ = [
    "objects",
    "projectile",
    "shooting",
    "OBJECTS",
    "TossObject",
    "FitResult",
    "Landing",
    "Trajectory",
    "eta_of",
    "fit_eta",
    "landing",
    "trajectory",
    "ShootingResult",
    "ballistic_min_speed",
    "min_speed_release",
    "two_stage_release",
]
