"""6D ellipsoidal limit surface of an area contact (Xu et al., T-RO 2019), and its linearisation.

A patch carrying normal force ``F`` admits friction wrenches ``f`` with ``fᵀ A f ≤ F²``. ``A ⪰ 0`` is
fitted to the sampled wrenches of unit normal force (`friction.friction_wrenches`) by least squares on
``fᵀ A f = 1`` over the 21 entries of a symmetric matrix, in scaled coordinates ``(force, torque / L)``
so that float32 works. Directions the samples do not span (a flat patch has no out-of-plane torque or
normal friction) get a stiff finite value, semi-axis `NULL_SEMI_AXIS` times the largest (0.1 %), so almost
no friction leaks there and nothing is infinite. The same 0.1 % in both dtypes: at 1 % the tipping friction
that leaked in float32 moved the float32 friction sets of the paper's shampoo bottle far enough from float64's
to flip lift verdicts; at 0.1 % the two dtypes agree.
"""

from __future__ import annotations

import dataclasses
from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np

from ._numerics import eps, jacobi_eigh, safe_div, spd_solve
from .friction import DEFAULT_FRICTION

NULL_SEMI_AXIS = {"float32": 1e-3, "float64": 1e-3}  # unspanned directions' semi-axis, relative to the largest

_ROWS, _COLS = np.triu_indices(6)  # the 21 free entries of a symmetric 6×6 matrix
JACOBI_SWEEPS = {"float32": 6, "float64": 7}  # a sweep past rounding on random and clustered 6×6 spectra


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class LimitSurface:
    """Fitted ellipsoid ``fᵀ A f ≤ F²`` of one patch (leading batch axes ``*`` allowed).

    Attributes:
        A_scaled: ``(*, 6, 6)`` for wrenches ``(force, torque / L)`` about the pressure centre.
        length_scale: ``L`` (m), ``(*,)``.
        center: pressure centre the torques refer to, ``(*, 3)``.
        residual: RMS of ``fᵀ A f − 1`` over the samples, ``(*,)``.
        psd_shift: largest raise of an eigenvalue of the fit to keep ``A`` positive definite (0 when the
            least-squares fit already was), ``(*,)``.
        num_null: number of directions the samples did not span, ``(*,)``.
        valid: the patch had contact, ``(*,)``.
    """

    A_scaled: jax.Array
    length_scale: jax.Array
    center: jax.Array
    residual: jax.Array
    psd_shift: jax.Array
    num_null: jax.Array
    valid: jax.Array

    @property
    def scaling(self) -> jax.Array:
        """``diag(1, 1, 1, 1/L, 1/L, 1/L)`` as a vector ``(*, 6)``."""
        ones = jnp.ones_like(self.length_scale)[..., None]
        inv = (1.0 / self.length_scale)[..., None]
        return jnp.concatenate([ones, ones, ones, inv, inv, inv], axis=-1)

    @property
    def A(self) -> jax.Array:
        """``A`` in SI units (force N, torque N·m, per unit normal force), ``(*, 6, 6)``."""
        s = self.scaling
        return s[..., :, None] * self.A_scaled * s[..., None, :]


def _quadratic_features(w: jax.Array) -> jax.Array:
    """Rows ``φ(f)`` with ``φ(f) · θ = fᵀ A f`` for ``θ`` the upper-triangle entries: ``(T, 21)``.

    Built from static slices, row by row of the triangle (the order of `_ROWS`, `_COLS`): an index gather
    is a slow XLA gather on CPU."""
    factor = jnp.where(_ROWS == _COLS, 1.0, 2.0).astype(w.dtype)
    return factor * jnp.concatenate([w[:, i:i + 1] * w[:, i:] for i in range(6)], axis=-1)


def _symmetric_from_upper(theta: jax.Array) -> jax.Array:
    """The symmetric ``(6, 6)`` whose upper triangle is ``theta`` ``(21,)`` (order of `_ROWS`, `_COLS`),
    assembled from static slices rather than a scatter."""
    entry = {(int(i), int(j)): theta[k] for k, (i, j) in enumerate(zip(_ROWS, _COLS, strict=True))}
    return jnp.stack([jnp.stack([entry[min(i, j), max(i, j)] for j in range(6)]) for i in range(6)])


def fit_limit_surface(wrenches_scaled: jax.Array, length_scale: jax.Array, center: jax.Array,
                      valid: jax.Array, ridge: float = 1e-9) -> LimitSurface:
    """Fit ``A`` to scaled friction wrenches ``(T, 6)`` of one patch (unit normal force).

    Least squares ``min Σ_t (f_tᵀ A f_t − 1)²`` over symmetric ``A``, solved in the whitened principal
    basis of the samples (so the normal equations are well conditioned however flat the patch) with a tiny
    relative ``ridge``. Directions whose extent is below `NULL_SEMI_AXIS` of the largest are pinned to that
    semi-axis. Eigenvalues of the fit below a floor (semi-axes beyond twice the longest sampled wrench, or
    negative ones) are raised to it (`LimitSurface.psd_shift` says by how much), and differentiated as the
    matrix function they are (`_floor_eigenvalues`). The basis, the whitening and the pinned set are held
    constant under differentiation: the least-squares fit itself does not depend on the basis, and
    eigenvector gradients are singular for the repeated eigenvalues of symmetric patches.
    """
    dtype = wrenches_scaled.dtype
    w = jnp.where(valid, wrenches_scaled, 0.0)
    second_moment = w.T @ w / w.shape[0]
    evals, basis = _eigh(jax.lax.stop_gradient(second_moment))
    largest = jnp.max(evals)
    top = jnp.where(largest > 1e3 * jnp.finfo(dtype).tiny, largest, 1.0)  # 1 for an all-zero patch
    nu = NULL_SEMI_AXIS[jnp.dtype(dtype).name]
    null = evals <= nu**2 * top  # (6,) directions the samples (nearly) do not span
    whiten = jnp.where(null, 0.0, jax.lax.rsqrt(jnp.where(null, 1.0, evals)))
    g = (w @ basis) * whiten  # whitened principal coordinates; null ones are zero
    X = _quadratic_features(g)
    gram = X.T @ X
    data_scale = jnp.maximum(jnp.trace(gram) / 21, jnp.finfo(dtype).tiny)
    pinned = null[_ROWS] | null[_COLS]  # (21,)
    # Pinned: diagonal semi-axis ν·sqrt(6·top) (points on an ellipsoid in R⁶ have second moment a²/6),
    # off-diagonal 0. Their feature columns are zero, so the prior alone sets them.
    prior = jnp.where((_ROWS == _COLS) & pinned, 1.0 / (6 * nu**2 * top), 0.0).astype(dtype)
    # The ridge keeps rank-deficient features (a two-sample patch) solvable; never below the dtype's eps.
    ridge = max(ridge, 100 * eps(dtype))
    lam = jnp.where(pinned, data_scale, ridge * data_scale).astype(dtype)
    # Σ_t φ(f_t) as a sum: XLA CPU runs X.T @ ones as a small batched matmul, three times slower.
    theta = spd_solve(gram + jnp.diag(lam), jnp.sum(X, axis=0) + lam * prior)
    A_white = _symmetric_from_upper(theta)
    unwhiten = jnp.where(null, 1.0, whiten)  # pinned entries are already in principal coordinates
    A = basis @ (unwhiten[:, None] * A_white * unwhiten[None, :]) @ basis.T
    A = 0.5 * (A + A.T)
    # Keep A positive definite: raise eigenvalues below a floor (a non-ellipsoidal sample set can give an
    # indefinite least-squares fit). The floor: no semi-axis longer than twice the largest sampled wrench
    # (every friction wrench of the patch is at most that long), and 10 eps of the largest eigenvalue. Without
    # the first an indefinite fit leaves friction all but unbounded in one direction (condition numbers of
    # 1e15 seen on real patches).
    reach = jnp.max(jnp.sum(w**2, axis=-1))
    reach_floor = jnp.where(reach > jnp.finfo(dtype).tiny * 1e4, 0.25 / jnp.where(reach > 0, reach, 1.0), 0.0)
    A, raise_by = _floor_eigenvalues(A, reach_floor)
    quad = jnp.einsum("ti,ij,tj->t", w, A, w)
    spanned = jnp.sum(w**2, axis=-1) > 0
    residual = jnp.sqrt(safe_div(jnp.sum(jnp.where(spanned, (quad - 1) ** 2, 0.0)), jnp.sum(spanned).astype(dtype)))
    return LimitSurface(A, length_scale, center, residual, jnp.max(raise_by), jnp.sum(null), jnp.asarray(valid))


@lru_cache(maxsize=16)
def _sphere_points_6d(num: int, seed: int) -> np.ndarray:
    """``num`` nearly even unit vectors in R⁶: Gaussian draws spread by a few rounds of repulsion."""
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(num, 6))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    for _ in range(50):
        diff = u[:, None] - u[None]
        d2 = np.sum(diff**2, -1) + np.eye(num)
        push = np.sum(diff / d2[..., None] ** 2, axis=1)
        u = u + 0.01 * push / np.max(np.linalg.norm(push, axis=1))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
    return u


def ellipsoid_directions(num: int = 256, seed: int = 0, dtype=jnp.float32) -> jax.Array:
    """Fixed, nearly even unit directions ``(M, 6)`` for `linearize`."""
    return jnp.asarray(_sphere_points_6d(int(num), int(seed)), dtype)


def linearize(surface: LimitSurface, directions: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The paper's M-hyperplane linearisation of one fitted ellipsoid (scaled coordinates).

    With ``A = R Rᵀ`` (Cholesky), points ``p_m = R⁻ᵀ u_m`` lie on ``pᵀ A p = 1`` and ``n_m = A p_m = R u_m``
    are the outward normals; the friction set becomes ``n_m · f ≤ F n_m · p_m``. This polytope contains the
    ellipsoid (it overestimates friction). Returns ``points, normals``, each ``(M, 6)``.
    """
    chol = jnp.linalg.cholesky(surface.A_scaled)
    points = jax.scipy.linalg.solve_triangular(chol.T, directions.T, lower=False).T
    normals = directions @ chol.T
    return points, normals


def patch_limit_surface(patch, twists, friction: float | jax.Array = DEFAULT_FRICTION) -> LimitSurface:
    """Friction wrenches of one patch for ``twists`` and the ellipsoid fitted to them (unit normal force).

    ``patch`` is a single `contact.ContactPatch` (no batch axes); ``vmap`` over jaws and grasps.
    """
    from .friction import friction_wrenches, patch_length

    wrenches = friction_wrenches(patch, twists, friction)
    return fit_limit_surface(wrenches, patch_length(patch), patch.center_of_pressure, patch.touches)


def grasp_limit_surfaces(geometry, gripper, grasp, twists, friction: float | jax.Array = DEFAULT_FRICTION, hits=None):
    """Both jaws' REACH patches and fitted limit surfaces for one grasp: ``(ContactPatch, LimitSurface)``,
    each with a leading jaw axis of 2; ``hits`` as for `contact.grasp_patches`. ``vmap`` over grasps."""
    from .contact import grasp_patches

    patches = grasp_patches(geometry, gripper, grasp, hits)
    return patches, jax.vmap(lambda p: patch_limit_surface(p, twists, friction))(patches)


def batch_limit_surfaces(patches, twists, friction: float | jax.Array = DEFAULT_FRICTION) -> LimitSurface:
    """`patch_limit_surface` of every patch of a batch (``contact.ContactPatch`` with any leading axes, e.g.
    ``(n, 2)``), with the friction wrenches of `friction.batch_friction_wrenches`: the same surfaces, at the
    cost of the samples in contact. For a whole batch under ``jit``; under ``vmap`` use `patch_limit_surface`."""
    from .friction import batch_friction_wrenches, patch_length

    shape = patches.weights.shape[:-1]
    flat = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[len(shape):]), patches)
    wrenches = batch_friction_wrenches(flat, twists, friction)
    surfaces = jax.vmap(fit_limit_surface)(wrenches, patch_length(flat), flat.center_of_pressure, flat.touches)
    return jax.tree.map(lambda x: x.reshape(shape + x.shape[1:]), surfaces)


def _eigh(a: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Eigenvalues (in no particular order) and eigenvectors of a symmetric ``(6, 6)``, by Jacobi sweeps."""
    return jacobi_eigh(a, JACOBI_SWEEPS[jnp.dtype(a.dtype).name])


def _floor(lam: jax.Array, reach_floor: jax.Array) -> jax.Array:
    """The eigenvalue floor: ``reach_floor`` or 10 eps of the largest eigenvalue, whichever is larger."""
    return jnp.maximum(10 * eps(lam.dtype) * jnp.maximum(jax.lax.stop_gradient(jnp.max(lam)), 1.0), reach_floor)


@jax.custom_jvp
def _floor_eigenvalues(A: jax.Array, reach_floor: jax.Array):
    """``V max(Λ, floor) Vᵀ`` for symmetric ``A = V Λ Vᵀ`` ``(6, 6)`` (floor: `_floor`), and by how much each
    eigenvalue rose. Computed as ``A + V diag(raise) Vᵀ``, so an ``A`` that needs no raise comes back exactly
    (rebuilding it from its eigenvectors would cost float32 the small eigenvalues of a fit with condition
    number ~1e6). One decomposition per fit (`_eigh`), shared by the derivative."""
    return _raised(A, reach_floor)[0]


def _raised(A, reach_floor):
    """``((A + V diag(raise) Vᵀ, raise), (λ, V, floor))``: the floored matrix and what its derivative needs."""
    lam, V = _eigh(A)
    floor = _floor(lam, reach_floor)
    raise_by = jnp.maximum(floor - lam, 0.0)
    return (A + (V * raise_by) @ V.T, raise_by), (lam, V, floor)


@_floor_eigenvalues.defjvp
def _floor_eigenvalues_jvp(primals, tangents):
    """The Daleckii–Krein derivative of the matrix function ``φ(λ) = max(λ, floor)``:
    ``dφ(A) = V (M ∘ Vᵀ dA V) Vᵀ`` with ``M_ij`` the divided difference ``(φ(λ_i) − φ(λ_j)) / (λ_i − λ_j)``
    (``φ'(λ_i)`` on ties), plus ``dfloor`` along the raised eigenvectors. Every ``M_ij`` lies in [0, 1], so
    repeated eigenvalues (symmetric patches) need no eigenvector derivatives. Holding the raise constant
    instead passes the indefinite fit's own eigenvalue derivative through a raised direction, which the
    solver then amplified into pose gradients of the wrong sign (seen on perturbations of a cup grasp)."""
    A, reach_floor = primals
    dA, dreach_floor = tangents
    out, (lam, V, floor) = _raised(A, reach_floor)
    dfloor = jnp.where(reach_floor >= floor, dreach_floor, 0.0)  # the eps term is held constant
    phi = lam + out[1]
    active = (lam > floor).astype(A.dtype)  # φ'(λ): 1 where the eigenvalue is its own
    same = active[:, None] == active[None, :]  # both kept (M = 1) or both raised (M = 0)
    diff = lam[:, None] - lam[None, :]  # non-zero where exactly one of the pair is raised
    M = jnp.where(same, active[:, None] * active[None, :], (phi[:, None] - phi[None, :]) / jnp.where(same, 1.0, diff))
    dA_eigen = V.T @ dA @ V
    # dA itself plus the correction (zero when nothing is raised, so dA passes unrounded).
    correction = V @ ((M - 1.0) * dA_eigen + jnp.diag((1.0 - active) * dfloor)) @ V.T
    dout = dA + 0.5 * (correction + correction.T)
    draise = (1.0 - active) * (dfloor - jnp.diag(dA_eigen))
    return out, (dout, draise)
