"""The extended state observer (ESO) of order n+1 (eq. (eso)) and its output saturation (28)."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jax import Array
from numpy.typing import ArrayLike

from esorl._base import validate as V
from esorl._base.export_cache import cached_jit
from esorl._base.options import RULES, check, default_sat_eps
from esorl._base.runtime import device_array
from esorl._core.saturation import saturate


def observer_matrix(L: ArrayLike) -> np.ndarray:
    """The matrix E of Section III-A: first column ``-L``, ones on the superdiagonal."""
    gains = np.asarray(L, dtype=float)
    m = gains.shape[0]
    E = np.diag(np.ones(m - 1), 1)
    E[:, 0] = -gains
    return E


def gains_from_poles(poles: ArrayLike) -> np.ndarray:
    """Observer gains L placing the eigenvalues of E at ``poles`` (pole placement, Remark 8).

    The characteristic polynomial of E is ``s^{n+1} + l_1 s^n + ... + l_{n+1}``, so L holds the
    coefficients of ``prod (s - p_k)``. All poles at -1 give the binomial gains the paper uses,
    ``[3, 3, 1]`` (n = 2) and ``[4, 6, 4, 1]`` (n = 3).
    """
    coeffs = np.poly(np.asarray(poles, dtype=complex))
    if np.abs(coeffs.imag).max() > 1e-9 * max(1.0, np.abs(coeffs).max()):
        raise V.fail("poles", np.asarray(poles).tolist(), "real poles or complex pairs")
    return coeffs.real[1:]


def is_hurwitz(L: ArrayLike) -> bool:
    """True when every eigenvalue of E (built from L) has a negative real part."""
    return bool(np.linalg.eigvals(observer_matrix(L)).real.max() < 0)


class ESO(eqx.Module):
    """Extended state observer of order n+1 with smoothly saturated outputs.

    ``dx̂_i/dt = x̂_{i+1} + (l_i/ε^i)(y - x̂_1)`` for i < n,
    ``dx̂_n/dt = x̂_{n+1} + (l_n/ε^n)(y - x̂_1) + f0(x̂) + g0(x̂) u``,
    ``dx̂_{n+1}/dt = (l_{n+1}/ε^{n+1})(y - x̂_1)`` (eq. (eso)), and the outputs
    ``x̄_i = M_i s(x̂_i / M_i)`` (eq. (28)).

    Parameters
    ----------
    L : sequence of float
        n+1 gains l_1..l_{n+1}; E must be Hurwitz. Give ``L`` or ``poles``, as in the TOML's
        ``[observer]``.
    eps : float
        ε in (0, 1).
    M : sequence of float, optional
        n+1 saturation bounds M_i (eq. (52)-(53)); ``None`` (or ``inf`` entries) for none.
    sat_eps : float, optional
        Width of the smooth saturation s(ν); defaults to ``eps`` as in the paper.
    poles : sequence of float, optional
        The n+1 eigenvalues of E instead of ``L`` (pole placement, :func:`gains_from_poles`; the
        observer's poles are then ``poles/ε``): ``ESO(poles=[-1, -1, -1], eps=0.02)`` is
        ``ESO(L=[3, 3, 1], eps=0.02)``.

    Raises
    ------
    ConfigError
        For both or neither of ``L`` and ``poles``, a missing ``eps``, or a bad value (named).
    """

    L: Array
    eps: Array
    M: Array
    sat_eps: Array

    def __init__(
        self,
        L: ArrayLike | None = None,
        eps: float | None = None,
        M: ArrayLike | None = None,
        sat_eps: float | None = None,
        *,
        poles: ArrayLike | None = None,
    ):
        if (L is None) == (poles is None):
            raise V.fail(
                "ESO.L" if L is not None else "ESO.poles", "both" if L is not None else None,
                "exactly one of L (gains) or poles (pole placement)",
            )  # fmt: skip
        if eps is None:
            raise V.fail("ESO.eps", None, "ε in (0, 1)")
        Lv = (
            V.vector("ESO.L", L)
            if poles is None
            else gains_from_poles(V.vector("ESO.poles", poles))
        )
        if Lv.shape[0] < 2:
            raise V.fail("ESO.L", L, "n+1 >= 2 gains")
        if not is_hurwitz(Lv):
            eig = np.linalg.eigvals(observer_matrix(Lv))
            raise V.fail(
                "ESO.L",
                Lv.tolist(),
                f"gains that make E Hurwitz (eigenvalues of E: {np.round(eig, 4).tolist()})",
            )
        e = check("observer.eps", eps, "ESO.eps")
        m = Lv.shape[0]
        Mv = (
            np.full(m, np.inf)
            if M is None
            else V.vector("ESO.M", M, m, allow_inf=True, what="one bound per x̂_1..x̂_{n+1}")
        )
        RULES["observer.M"].check_rows("ESO.M", Mv)
        self.L = device_array(Lv)
        self.eps = device_array(e)
        self.M = device_array(Mv)
        self.sat_eps = device_array(
            default_sat_eps(e)
            if sat_eps is None
            else check("observer.sat_eps", sat_eps, "ESO.sat_eps")
        )

    @classmethod
    def from_poles(cls, poles: ArrayLike, eps: float, M: ArrayLike | None = None) -> ESO:
        """An ESO whose E has eigenvalues ``poles`` (so the observer poles are ``poles/ε``)."""
        return cls(eps=eps, M=M, poles=poles)

    @property
    def order(self) -> int:
        """n + 1."""
        return int(self.L.shape[0])

    def output(self, xhat: Array) -> Array:
        """Saturated estimate x̄ = M s(x̂/M) (eq. (28)), all n+1 components."""
        return saturate(xhat, self.M, self.sat_eps)

    def derivative(self, xhat: Array, y: Array, f0: Array, g0: Array, u: Array) -> Array:
        """Right-hand side of the ESO given y, the applied u and f0(x̂), g0(x̂)."""
        m = self.order
        powers = self.eps ** jnp.arange(1, m + 1)
        inj = self.L / powers * (y - xhat[0])
        chain = jnp.concatenate([xhat[1:], jnp.zeros(1)])
        model = jnp.zeros(m).at[m - 2].set(f0 + g0 * u)
        return chain + inj + model


@cached_jit  # filter_jit, its trace kept by the export cache (the start's x̄ in a fresh process)
def eso_output(eso: ESO, xhat: Array) -> Array:
    """:meth:`ESO.output` as one compiled program, for calls outside a trace (x̄(0))."""
    return eso.output(xhat)
