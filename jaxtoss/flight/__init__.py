"""Stage 1, free flight: the tossed objects, flight under quadratic drag, minimum-speed shooting.

Modules, one concept each: ``objects`` (``TossObject``: size, mass, drag; eta of Eq. 8),
``projectile`` (free flight, Eq. 6-8: landing point, flight time, ``fit_eta``; the one RK4
step), ``shooting`` (minimum-speed release velocities, Sec. 4.1.2, Eq. 12-13; the one
golden-section search), ``dataset`` (the shooting dataset the throwing map is trained on: its
domain and file format). Imports nothing of a later stage.
"""

from jaxtoss.flight import dataset, objects, projectile, shooting
from jaxtoss.flight.dataset import Domain, ShootingDataset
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
from jaxtoss.flight.sector import sample_sector
from jaxtoss.flight.shooting import (
    ShootingConfig,
    ShootingResult,
    TwoStageConfig,
    ballistic_min_speed,
    golden_section_max,
    min_speed_release,
    two_stage_release,
)

__all__ = [
    "OBJECTS",
    "Domain",
    "FitResult",
    "Landing",
    "ShootingConfig",
    "ShootingDataset",
    "ShootingResult",
    "TossObject",
    "Trajectory",
    "TwoStageConfig",
    "ballistic_min_speed",
    "dataset",
    "eta_of",
    "fit_eta",
    "golden_section_max",
    "landing",
    "min_speed_release",
    "objects",
    "projectile",
    "sample_sector",
    "shooting",
    "trajectory",
    "two_stage_release",
]
