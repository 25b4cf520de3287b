"""jaxtoss: a JAX-accelerated, differentiable toss planner for a dual-arm robot.

Implements, then goes beyond, M. Bombile and A. Billard, "Bimanual dynamic grabbing and tossing
of objects onto a moving target". Data flows one way; each module imports only from the stages
before it:

================  ==========================================================================
``projectile``    free flight under quadratic drag (Eq. 6-8): landing point, flight time
``shooting``      minimum-speed release velocities (Sec. 4.1.2, Eq. 12-13), batched
``mixture``       GMM by EM and Gaussian mixture regression (Eq. 9, 43-51)
``robot``         the iiwa 7 / iiwa 14 dual arm: kinematics and grasp constraints (Eq. 3-5)
================  ==========================================================================

The shipped files (``assets/``, ``configs/``) are installed as ``jaxtoss.assets`` and
``jaxtoss.configs``; in a checkout ``jaxtoss/assets`` and ``jaxtoss/configs`` link to them.
"""

from jaxtoss import mixture, projectile, robot, shooting
from jaxtoss.mixture import GMM
from jaxtoss.projectile import FitResult, Landing, Trajectory, eta_of, fit_eta, landing, trajectory
from jaxtoss.robot import Arm, DualArm
from jaxtoss.shooting import (
    ShootingResult,
    ballistic_min_speed,
    min_speed_release,
    two_stage_release,
)

__version__ = "0.1.0"

__all__ = [
    "__version__",
    # modules
    "projectile",
    "shooting",
    "mixture",
    "robot",
    # free flight
    "Landing",
    "Trajectory",
    "FitResult",
    "landing",
    "trajectory",
    "eta_of",
    "fit_eta",
    # shooting
    "ShootingResult",
    "ballistic_min_speed",
    "min_speed_release",
    "two_stage_release",
    # mixture, robot
    "GMM",
    "Arm",
    "DualArm",
]
