"""The tossable workspace model (Sec. 5, Eq. 30): ``TossableWorkspace`` and its queries.

A position ``x`` is tossable when its likelihood under the GMM of the feasible positions
(Eq. 30)

    P(x | M_toss) = sum_k pi_k N(x | mu_k, Sigma_k)

is at least ``delta_toss``. How the model is learned (sampling, labelling with the
release-state solver, the BIC fit, held-out validation) is ``jaxtoss.planning.workspace``;
the file format (``save``, ``load``) and the shipped model (``default``) are here.

Scaling of the likelihood: ``likelihood`` is Eq. 30 itself, the mixture's probability density
in 1/m^3 (it integrates to 1 over space). Its level is about one over the volume of the
tossable region, so a value of ``delta`` depends on that volume (the robot, the object, the
sampled domain) and compares with the paper's 0.15 only through that volume. For a scale-free
comparison the training metadata (``info``) also records ``delta / max`` with ``max`` the
largest likelihood over the feasible training points.

Another object: the workspace depends on eta (Eq. 8) through the release-state solver. We keep
**one model per eta**: ``TossableWorkspace`` stores the eta it was trained for (``.eta``,
``check_eta``), ``TossableWorkspace.default()`` is the paper's box (``workspace.BOX_ETA``, the
eta of ``TossObject.paper_box()``), and a model for another object is trained by
``experiments/make_workspace.py eta=...`` (or ``object=...``) and read with ``load``.
Reasons: the interception queries one object at a time; a 4-D GMM over ``(x, eta)`` would
need a labelled dataset per eta value anyway, and many more components than the 3-D one
(docs/workspace.md); and the 3-D likelihood is the paper's Eq. 30 with its threshold.

Queries (``likelihood``, ``log_likelihood``, ``is_tossable``) take ``(..., 3)`` positions (world
frame, m) and broadcast over leading batch dimensions (``jaxtoss._batching`` over a
single-instance kernel); they work under ``jax.jit``/``jax.vmap`` and autodiff: the workspace
is a registered dataclass pytree (its arrays are leaves, its JSON metadata static), so it can
be a jit argument, a vmapped argument or a closed-over constant. Shapes are checked eagerly
(``ValueError``); values are not: a non-finite position (or one so far away that its quadratic
forms overflow) has likelihood 0, log-likelihood ``-inf`` and is not tossable (never NaN). A
query is an unrolled evaluation of the K whitened quadratic forms (lower-triangular whitening
factors precomputed by Cholesky) and a log-sum-exp, elementwise code that XLA fuses: no GEMM
(no TF32 rounding on GPUs).

References:
  M. Bombile, A. Billard, "Bimanual dynamic grabbing and tossing of objects onto a moving
  target", Sec. 5 (Eq. 23 for the labels, Eq. 30 and the threshold delta_toss, Fig. 12-13).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import pathlib

import jax
import jax.numpy as jnp
import numpy as np

from jaxtoss._batching import broadcast_apply
from jaxtoss._checks import check_array, check_eta, is_traced
from jaxtoss._precision import highest_precision
from jaxtoss.learning import mixture
from jaxtoss.resources import asset_path, read_npz, write_npz

__all__ = ["ETA_MATCH_TOL", "TossableWorkspace"]

ETA_MATCH_TOL = 1e-2
"""Relative eta difference ``TossableWorkspace.check_eta`` accepts as the same object."""

_FORMAT = "jaxtoss.workspace"  # the file format's name (kept when the module moved)
_VERSION = 1


# --------------------------------------------------------------------------------------------
# The model (Eq. 30 and delta_toss)


@dataclasses.dataclass(frozen=True, eq=False)
class TossableWorkspace:
    """The learned tossable workspace of one object (a registered pytree; build with
    ``from_gmm``, read with ``load`` or ``default``).

    Attributes:
      gmm: ``mixture.GMM`` of the feasible positions: weights (K,), means (K, 3),
        covariances (K, 3, 3), world frame (m).
      factors: ``mixture.CholeskyMixture`` of ``gmm`` (log normalisers (K,), means (K, 3),
        lower-triangular whitening factors (K, 3, 3)), precomputed for the queries.
      threshold: () ``delta_toss``, the likelihood (1/m^3) a tossable position reaches.
      eta: () drag parameter of the object the workspace was trained for (1/m).
      info_json: static metadata (a meta field of the pytree): JSON text of the training
        configuration, dataset size, timings and held-out metrics.

    Equality is identity (the fields are arrays); ``replace`` makes a changed copy.
    """

    gmm: mixture.GMM
    factors: mixture.CholeskyMixture
    threshold: jax.Array
    eta: jax.Array
    info_json: str = "{}"

    # ---- construction and files ------------------------------------------------------------

    @classmethod
    def from_gmm(cls, gmm: mixture.GMM, threshold, eta, info: dict | None = None,
                 ) -> TossableWorkspace:
        """A workspace from a 3-D GMM, a threshold (1/m^3) and the object's eta (1/m).

        Raises:
          ValueError: the GMM is not 3-D, or ``threshold`` is not positive and finite, or
            ``eta`` is negative or not finite.
        """
        gmm = mixture.GMM(*(jnp.asarray(a) for a in gmm))
        if gmm.means.ndim != 2 or gmm.means.shape[-1] != 3:
            raise ValueError(f"gmm: need means of shape (K, 3), got {gmm.means.shape}")
        if not is_traced(threshold):
            check_array("threshold", threshold)
            if not float(threshold) > 0:
                raise ValueError(f"threshold: need a positive value (1/m^3), got {threshold!r}")
        check_eta(eta)
        dtype = gmm.means.dtype
        return cls(gmm, mixture.factorize(gmm), jnp.asarray(threshold, dtype),
                   jnp.asarray(eta, dtype), json.dumps(info or {}, sort_keys=True))

    @classmethod
    def default(cls) -> TossableWorkspace:
        """The model shipped in ``assets/tossable_workspace.npz``: the paper's box,
        eta = ``BOX_ETA`` (cached; float64 under x64)."""
        return _default(bool(jax.config.jax_enable_x64))

    @classmethod
    def load(cls, path: str | os.PathLike) -> TossableWorkspace:
        """Read a workspace written by ``save``.

        Raises:
          FileNotFoundError: the file does not exist (the message names it).
          ValueError: not a readable ``.npz``, not a workspace file, missing or malformed
            entries, or an invalid GMM; the message names the file and what is wrong.
        """
        path = pathlib.Path(path)
        name = str(path)
        raw = read_npz(path, ("meta", "threshold", "eta"), "tossable-workspace")
        meta_text, threshold, eta = str(raw["meta"]), raw["threshold"], raw["eta"]
        try:
            meta = json.loads(meta_text)
            if meta.get("format") != _FORMAT:
                raise ValueError(f"format is {meta.get('format')!r}, expected {_FORMAT!r}")
            info = meta.get("info", {})
        except (ValueError, AttributeError) as err:
            raise ValueError(f"tossable-workspace file {name!r}: bad meta entry "
                             f"({err!r})") from err
        if threshold.shape != () or not (np.isfinite(threshold) and threshold > 0):
            raise ValueError(f"tossable-workspace file {name!r}: threshold must be one "
                             f"positive finite value, got {threshold!r}")
        if eta.shape != () or not (np.isfinite(eta) and eta >= 0):
            raise ValueError(f"tossable-workspace file {name!r}: eta must be one finite "
                             f"value >= 0, got {eta!r}")
        gmm = mixture.load(path)  # validates the GMM; its errors name the file
        if gmm.means.shape[-1] != 3:
            raise ValueError(f"tossable-workspace file {name!r}: GMM has D = "
                             f"{gmm.means.shape[-1]}, need 3")
        return cls.from_gmm(gmm, threshold, eta, info)

    def save(self, path: str | os.PathLike) -> pathlib.Path:
        """Write to ``.npz`` (GMM, threshold, eta, info as JSON; ``resources.write_npz``).
        Returns the path."""
        meta = {"format": _FORMAT, "version": _VERSION, "info": self.info}
        return write_npz(path, {
            "weights": self.gmm.weights, "means": self.gmm.means,
            "covariances": self.gmm.covariances, "threshold": self.threshold, "eta": self.eta,
            "meta": json.dumps(meta, sort_keys=True)})

    def astype(self, dtype) -> TossableWorkspace:
        """The same workspace with every array cast to ``dtype``."""
        return jax.tree.map(lambda a: jnp.asarray(a, dtype), self)

    def replace(self, **changes) -> TossableWorkspace:
        """A copy with some fields changed (``info=dict`` sets ``info_json``)."""
        if "info" in changes:
            changes["info_json"] = json.dumps(changes.pop("info"), sort_keys=True)
        return dataclasses.replace(self, **changes)

    # ---- properties ------------------------------------------------------------------------

    @property
    def info(self) -> dict:
        """Training configuration, timings and held-out metrics (parsed ``info_json``)."""
        return json.loads(self.info_json)

    @property
    def n_components(self) -> int:
        """Number of Gaussian components K."""
        return int(self.gmm.weights.shape[0])

    @property
    def dtype(self):
        """Floating dtype of the parameters."""
        return self.gmm.means.dtype

    def check_eta(self, eta, tol: float = ETA_MATCH_TOL) -> None:
        """Raise ``ValueError`` when ``eta`` is not the object this workspace was trained for
        (relative tolerance ``tol``); eager only (a no-op on traced values)."""
        if is_traced(eta, self.eta):
            return
        mine = float(self.eta)
        if not abs(float(eta) - mine) <= tol * max(abs(mine), 1e-12):
            raise ValueError(f"eta: this tossable workspace was trained for eta = {mine:.6g} "
                             f"1/m, got {float(eta):.6g}; train one for this object with "
                             f"experiments/make_workspace.py eta={float(eta):.6g}")

    # ---- queries ---------------------------------------------------------------------------

    def log_likelihood(self, x) -> jax.Array:
        """Log of Eq. 30, ``log sum_k pi_k N(x | mu_k, Sigma_k)``.

        Broadcasts over leading batch dimensions.

        Args:
          x: (..., 3) positions (world frame, m).

        Returns:
          (...,) log-density (log 1/m^3); ``-inf`` where ``x`` is not finite.

        Raises:
          ValueError: eagerly, when the last dimension of ``x`` is not 3.
        """
        return _query(_log_likelihood_jit, self, x)

    def likelihood(self, x) -> jax.Array:
        """Eq. 30, the mixture density ``P(x | M_toss)`` (1/m^3); 0 where ``x`` is not finite.

        Broadcasts over leading batch dimensions.

        Args:
          x: (..., 3) positions (world frame, m).

        Returns:
          (...,) density.
        """
        return _query(_likelihood_jit, self, x)

    def is_tossable(self, x) -> jax.Array:
        """Whether ``P(x | M_toss) >= delta_toss`` (Sec. 5); False where ``x`` is not finite.

        Broadcasts over leading batch dimensions.

        Args:
          x: (..., 3) positions (world frame, m).

        Returns:
          (...,) bool.
        """
        return _query(_is_tossable_jit, self, x)


jax.tree_util.register_dataclass(TossableWorkspace,
                                 data_fields=["gmm", "factors", "threshold", "eta"],
                                 meta_fields=["info_json"])


def _query(kernel, ws: TossableWorkspace, x):
    """A single-point kernel ``kernel(ws, x (3,))`` over the leading dimensions of ``x``."""
    check_array("x", x, last_dims=(3,), finite=False)
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(jnp.result_type(float))
    return broadcast_apply(functools.partial(kernel, ws), (x,), (1,))


@highest_precision
def _log_density(factors: mixture.CholeskyMixture, x):
    """x: (D,) finite -> () log mixture density, by unrolled lower-triangular whitening;
    ``-inf`` (not NaN) for a point so far away that the quadratic forms overflow.

    ``z_i = sum_{j <= i} W_ij (x_j - mu_j)`` for every component, elementwise (vmapped over
    points, XLA fuses it into one loop; no (n, K, D) array in memory on GPU).
    """
    d = x - factors.mean  # (K, D)
    w = factors.whiten
    quad = 0.0
    for i in range(x.shape[-1]):
        z = sum(w[:, i, j] * d[:, j] for j in range(i + 1))
        quad = quad + z * z
    q = factors.log_norm - 0.5 * quad  # (K,); -inf where z * z overflows (x far away)
    top = jnp.max(q)
    finite = jnp.isfinite(top)
    shift = jnp.where(finite, top, 0.0)
    out = shift + jnp.log(jnp.sum(jnp.exp(q - shift)))
    return jnp.where(finite, out, -jnp.inf)


def _log_likelihood_one(ws: TossableWorkspace, x):
    """ws: the workspace; x: (3,) one position -> () log-likelihood (single instance)."""
    dtype = jnp.result_type(ws.dtype, x.dtype)
    factors = jax.tree.map(lambda a: a.astype(dtype), ws.factors)
    x = x.astype(dtype)
    finite = jnp.all(jnp.isfinite(x))
    safe = jnp.where(finite, x, factors.mean[0])
    return jnp.where(finite, _log_density(factors, safe), -jnp.inf)


def _likelihood_one(ws: TossableWorkspace, x):
    return jnp.exp(_log_likelihood_one(ws, x))


def _is_tossable_one(ws: TossableWorkspace, x):
    ll = _log_likelihood_one(ws, x)
    return ll >= jnp.log(ws.threshold.astype(ll.dtype))


# One compiled kernel per workspace structure, dtype and batch bucket for eager calls; inside
# a caller's jit or vmap they simply inline.
_log_likelihood_jit = jax.jit(_log_likelihood_one)
_likelihood_jit = jax.jit(_likelihood_one)
_is_tossable_jit = jax.jit(_is_tossable_one)


@functools.lru_cache(maxsize=2)
def _default(x64: bool) -> TossableWorkspace:
    return TossableWorkspace.load(asset_path("tossable_workspace.npz"))
