"""Learned inverse throwing map (Sec. 4.1, Eq. 9-12, 43-51): landing point and eta -> velocity.

``ThrowingMap`` predicts the minimum-speed release velocity ``v_r(x_bar, eta)`` (Eq. 9 / 43) for
a landing point ``x_bar`` relative to the release point, and its Jacobian ``dv_r / dx_bar``
(the ``J_vr`` of Eq. 11; Appendix 9.1). It is a Gaussian mixture regression (GMR,
``jaxtoss.learning.mixture``) trained on minimum-speed shooting solutions
(``jaxtoss.flight.shooting``, stored as ``jaxtoss.flight.dataset`` describes).

This module is the throwing map's one namespace; the code lives in one module per concept:

* ``jaxtoss.learning.throwing_features``: the GMR coordinates of the three parameterisations
  (``PARAMETERISATIONS``; ``"similarity"``, the shipped one, by the scaling of Eq. 8 and the
  drag-free optimum of Eq. 12): ``features``, ``targets`` and the decoding of a velocity.
* ``jaxtoss.learning.throwing_map_model``: the ``ThrowingMap`` pytree, its queries (Eq. 9 /
  43 and the closed-form Jacobian of Eq. 44-51 chained with the coordinate changes), its
  domain checks, file format and the shipped default.
* ``jaxtoss.learning.throwing_map_training``: ``train`` (EM and BIC on standardised GMR data)
  and the held-out evaluation (``landing_errors``, ``predict_chunked``, ``metrics``,
  ``evaluate``).
* ``jaxtoss.learning.refinement``: ``refine``, Newton steps on the landing error through the
  differentiable rollout (Eq. 8), so that the release lands within 1 mm.

The comparison of the parameterisations is in ``docs/throwing_map.md``.

References:
  M. Bombile, A. Billard, "Bimanual dynamic grabbing and tossing of objects onto a moving
  target", Sec. 4.1 (Eq. 9-12, Fig. 4), Eq. 43 (eta-parameterised GMR), Appendix 9.1 (Eq. 44-51).
"""

from __future__ import annotations

from jaxtoss.learning.refinement import (
    REFINE_MAX_ITERATIONS,
    REFINE_TOL,
    RefineResult,
    refine,
)
from jaxtoss.learning.throwing_features import _N_IN as _N_IN
from jaxtoss.learning.throwing_features import _N_OUT as _N_OUT
from jaxtoss.learning.throwing_features import PARAMETERISATIONS, features, targets
from jaxtoss.learning.throwing_features import _decode_one as _decode_one
from jaxtoss.learning.throwing_features import _features_one as _features_one
from jaxtoss.learning.throwing_map_model import DOMAIN_TOL, ThrowingMap
from jaxtoss.learning.throwing_map_queries import _gmr_value_jac as _gmr_value_jac
from jaxtoss.learning.throwing_map_queries import _predict_one as _predict_one
from jaxtoss.learning.throwing_map_training import (
    DEFAULT_N_COMPONENTS,
    DEFAULT_PARAMETERISATION,
    EVAL_CHUNK_SIZE,
    evaluate,
    landing_errors,
    metrics,
    predict_chunked,
    train,
)

__all__ = [
    "DEFAULT_N_COMPONENTS",
    "DEFAULT_PARAMETERISATION",
    "DOMAIN_TOL",
    "EVAL_CHUNK_SIZE",
    "PARAMETERISATIONS",
    "REFINE_MAX_ITERATIONS",
    "REFINE_TOL",
    "RefineResult",
    "ThrowingMap",
    "evaluate",
    "features",
    "landing_errors",
    "metrics",
    "predict_chunked",
    "refine",
    "targets",
    "train",
]
