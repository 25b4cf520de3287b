"""Gaussian mixture models in JAX: EM fitting, BIC selection and Gaussian mixture regression.

The learned inverse throwing map of the paper is a GMM over throwing situations fitted by
expectation-maximisation (Sec. 4.1.2), queried by Gaussian mixture regression (GMR, Eq. 9 and
its eta-parameterised form Eq. 43) with the closed-form Jacobian of the regression (Appendix
9.1, Eq. 44-51). This module is their one namespace; the code lives in one module per concept:

* ``jaxtoss.learning.gmm``: the mixture ``GMM(weights, means, covariances)``, its Cholesky
  form ``CholeskyMixture``, densities, responsibilities, sampling, marginals and files.
* ``jaxtoss.learning.regression``: GMR (Eq. 9, 43) and its Jacobian (Eq. 44-51): ``GMRModel``
  precomputed once by ``condition(gmm, in_dims)``, then ``regress`` and friends.
* ``jaxtoss.learning.em``: EM with k-means++ initialisation (``EMConfig``, ``fit``,
  ``fit_from``, ``initialize``) and BIC selection (``bic``, ``select_bic``).

Each module's docstring says where it departs from the paper. Everything is a pure function
over small ``NamedTuple`` pytrees; float32 and float64 both work, and every kernel traces its
matrix products at ``HIGHEST`` precision (``jaxtoss._precision.highest_precision``).

References:
  M. Bombile and A. Billard, "Bimanual dynamic grabbing and tossing of objects onto a moving
  target", Eq. 9 (GMR), 43 (eta-parameterised GMR), 44-51 (its Jacobian).
"""

from __future__ import annotations

from jaxtoss.learning.em import (
    EMPTY_COUNT_EPS,
    BICResult,
    EMConfig,
    FitInfo,
    bic,
    fit,
    fit_from,
    initialize,
    select_bic,
)
from jaxtoss.learning.em import _fit_from_jit as _fit_from_jit
from jaxtoss.learning.em import _fit_jit as _fit_jit
from jaxtoss.learning.gmm import (
    GMM,
    CholeskyMixture,
    factorize,
    load,
    log_prob,
    marginal,
    n_parameters,
    responsibilities,
    sample,
    save,
)
from jaxtoss.learning.regression import (
    GMRModel,
    condition,
    input_log_prob,
    input_responsibilities,
    regress,
    regress_jacobian,
    regress_jacobian_closed_form,
    regress_with_jacobian,
)
from jaxtoss.learning.regression import _regress as _regress

__all__ = [
    "EMPTY_COUNT_EPS",
    "GMM",
    "BICResult",
    "CholeskyMixture",
    "EMConfig",
    "FitInfo",
    "GMRModel",
    "bic",
    "condition",
    "factorize",
    "fit",
    "fit_from",
    "initialize",
    "input_log_prob",
    "input_responsibilities",
    "load",
    "log_prob",
    "marginal",
    "n_parameters",
    "regress",
    "regress_jacobian",
    "regress_jacobian_closed_form",
    "regress_with_jacobian",
    "responsibilities",
    "sample",
    "save",
    "select_bic",
]
