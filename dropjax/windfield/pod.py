"""Proper orthogonal decomposition (POD) synthesis: the paper's method, one eigh per frequency.

At each frequency f_k the cross-spectral matrix S = Phi diag(lambda) Phi^T; mode m gets the
deterministic amplitude sqrt(2 lambda_m df) and a random phase theta_mk, and the Fourier
coefficient at height/component i is c_ik = sum_m Phi_im sqrt(2 lambda_m df) exp(i theta_mk).
Then E[c c^H] = 2 S df and the realised variance of every series is the sum of S_ii df over the
synthesised band up to random cross terms between modes that share a frequency.

`jnp.linalg.eigh` (LAPACK syevd on CPU, cuSOLVER on GPU) on batches of `chunk` matrices. On the
2-core development machine it took 2.5-2.7 ms per 240 x 240 float32 matrix, the same as
`scipy.linalg.eigh(driver="evd")` and faster than `numpy.linalg.eigh` (4.5-6 ms), so the pure-JAX
path is used (it also runs unchanged on a GPU).
"""
from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp

from .coherence import floor_small, normalized_blocks
from .spectra import SpectralParams


def pd_tolerance(n: int, dtype) -> float:
    """Smallest eigenvalue ratio lambda_min / lambda_max accepted as rounding (10 n eps)."""
    return 10.0 * n * float(jnp.finfo(dtype).eps)


def pod_modes(s):
    """POD factor H = Phi sqrt(lambda) of symmetric matrices `s` (b, n, n), so H H^T = s.

    The matrices are divided by their largest diagonal entry and floored (no subnormals reach
    LAPACK); negative eigenvalues within rounding are set to zero.

    **Returns:** `(H (b, n, n), ratio (b,))`, ratio = lambda_min / lambda_max (negative beyond
    `pd_tolerance` means the matrix is not positive semi-definite).
    """
    scale = jnp.max(jnp.diagonal(s, axis1=1, axis2=2), axis=1)
    # s is exactly symmetric by construction (a_i a_j M_ij, M symmetric): skip symmetrising
    lam, vec = jnp.linalg.eigh(floor_small(s / scale[:, None, None]), symmetrize_input=False)
    ratio = lam[:, 0] / lam[:, -1]
    pos = lam > 0
    # double where: sqrt has an infinite derivative at 0, which times the zero derivative of
    # the clipping would give NaN gradients
    amp = jnp.where(pos, jnp.sqrt(jnp.where(pos, lam, 1.0) * scale[:, None]), 0.0)
    return vec * amp[:, None, :], ratio


def serialize(later, earlier):
    """`later` made to depend on `earlier` (returns both), so XLA runs them one after the other.

    jaxlib's CPU LAPACK kernels split a batch over XLA's intra-op thread pool and wait for it;
    two such kernels running side by side on a 2-thread pool can each hold a thread while
    waiting for the other's work: a deadlock we met on the 2-core machine. Chaining the
    factorisations of the two blocks keeps one LAPACK batch in flight at a time. The link is
    arithmetic (`later + 0 * earlier[0...]`): an optimisation barrier is removed before the
    CPU runtime schedules by buffer dependencies, and XLA does not fold x * 0 for floats.
    """
    scalar = jnp.ravel(earlier)[0].real * 0
    return later + scalar.astype(later.dtype), earlier


def unit_phasors(key, ks, m: int, dtype):
    """cos and sin of phases 2 pi U(0, 1), one stream per frequency index (fold_in(key, k)).

    The phases of frequency k do not depend on the chunking or on any other frequency.

    **Returns:** `(cos, sin)`, each (len(ks), m).
    """
    def draw(k):
        return jax.random.uniform(jax.random.fold_in(key, k), (m,), dtype=dtype)
    theta = 2.0 * jnp.pi * jax.vmap(draw)(ks)
    return jnp.cos(theta), jnp.sin(theta)


def _apply(h, cos, sin):
    """Complex coefficients h @ exp(i theta) from two real batched mat-vecs."""
    re = jnp.einsum("bij,bj->bi", h, cos)
    im = jnp.einsum("bij,bj->bi", h, sin)
    return jax.lax.complex(re, im)


@partial(jax.jit, static_argnames=("size",))
def pod_chunk(params: SpectralParams, prof, z, df, k0, key_v, key_uw, *, size: int):
    """POD coefficients for the frequency bins k0 ... k0 + size - 1 (f = k df).

    **Arguments:** `params`; `prof` = `profiles(params, z)`; `z` (N,) heights; `df` bin width
    (Hz); `k0` first bin (traced, so every chunk reuses one compilation); `key_v`, `key_uw` the
    phase streams of the two blocks.

    **Returns:** `(c_v (size, N), c_uw (size, 2N), ratio (size,))`, coefficients without the
    sqrt(2 df) factor, and the worse eigenvalue ratio of the two blocks.
    """
    ks = k0 + jnp.arange(size)
    f = ks.astype(z.dtype) * df
    a_v, m_v, a_uw, m_uw = normalized_blocks(params, z, f, prof)
    h_v, r_v = pod_modes(a_v[:, :, None] * m_v * a_v[:, None, :])
    s_uw = a_uw[:, :, None] * m_uw * a_uw[:, None, :]
    s_uw, h_v = serialize(s_uw, h_v)
    h_uw, r_uw = pod_modes(s_uw)
    c_v = _apply(h_v, *unit_phasors(key_v, ks, h_v.shape[-1], z.dtype))
    c_uw = _apply(h_uw, *unit_phasors(key_uw, ks, h_uw.shape[-1], z.dtype))
    return c_v, c_uw, jnp.minimum(r_v, r_uw)
