"""Stage 2, learning: Gaussian mixtures and the inverse throwing map learned from shooting.

Modules, in dependency order: ``gmm`` (the GMM pytree, densities, sampling, files), ``regression``
(Gaussian mixture regression and its Jacobian, Eq. 9, 43-51), ``gmr_products`` (the same
sums for large batches as one matrix product), ``em`` (EM with its settings
``EMConfig``, k-means++, BIC), ``mixture`` (the three in one namespace), ``throwing_features``
(the GMR coordinates, Eq. 8, 12), ``throwing_map_model`` (the ``ThrowingMap`` pytree and its
queries), ``throwing_map_training`` (training and held-out evaluation), ``refinement``
(``refine`` through the rollout), ``throwing_map`` (the inverse throwing map in one namespace,
Sec. 4.1). Imports only from ``jaxtoss.flight`` and the utilities.
"""

from jaxtoss.learning import gmm, regression, gmr_products, em, mixture  # noqa: I001 (order)
from jaxtoss.learning import throwing_features, throwing_map_model  # noqa: I001 (order)
from jaxtoss.learning import throwing_map_training, refinement, throwing_map  # noqa: I001
from jaxtoss.learning.mixture import GMM, EMConfig
from jaxtoss.learning.throwing_map import RefineResult, ThrowingMap, refine

__all__ = ["GMM", "EMConfig", "RefineResult", "ThrowingMap", "em", "gmm", "gmr_products",
           "mixture", "refine", "refinement", "regression", "throwing_features", "throwing_map",
           "throwing_map_model", "throwing_map_training"]
