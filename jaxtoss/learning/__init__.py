"""Stage 2, learning: Gaussian mixtures and the inverse throwing map learned from shooting.

Modules: ``mixture`` (GMM by EM with its settings ``EMConfig``, BIC, Gaussian mixture
regression, Eq. 9, 43-51), ``throwing_map`` (the inverse throwing map: GMR of minimum release
velocities, Sec. 4.1). Imports only from ``jaxtoss.flight`` and the utilities.
"""

from jaxtoss.learning import mixture, throwing_map
from jaxtoss.learning.mixture import GMM, EMConfig
from jaxtoss.learning.throwing_map import RefineResult, ThrowingMap, refine

__all__ = ["GMM", "EMConfig", "RefineResult", "ThrowingMap", "mixture", "refine", "throwing_map"]
