"""The bending coefficients v(dl_c, psi) and k(dl_c, psi): row fits of Tables I and II and
their smooth interpolation across bending directions.

Each table row (one direction psi_j) is fitted in dl_c by least squares (v quadratic, k
quartic by default). Between rows a coefficient is f(dl_c, psi) = sum_i a_i(dl_c) cos(4 i psi):
even about psi = 0 and about psi = 45 degrees (the mirrors of the four-wire layout), smooth in
the bending direction Phi because cos(4 psi) = cos(4 Phi), and equal to the row fits at the
tabulated directions. Every a_i is itself a polynomial in dl_c, so f is evaluated exactly
the same way on numbers (numpy) and on CasADi symbols.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from wristctl.config import CoefficientTables


@dataclass(frozen=True)
class DirectionalPolynomial:
    """f(dl_c, psi) = sum_i cos(4 i psi) * poly_i(dl_c).

    Attributes
    ----------
    harmonics : ndarray, shape (n, degree + 1)
        Row i holds the coefficients of poly_i, highest power first (numpy.polyval order).
    rows : ndarray, shape (n, degree + 1)
        The least-squares row fits at the tabulated directions, highest power first.
    psi : ndarray, shape (n,)
        The tabulated directions (rad).
    """

    harmonics: np.ndarray
    rows: np.ndarray
    psi: np.ndarray

    @classmethod
    def fit(cls, psi: np.ndarray, dl_c: np.ndarray, table: np.ndarray, degree: int) -> DirectionalPolynomial:
        """Fit each row of `table` (shape (len(psi), len(dl_c))) by a polynomial of `degree`."""
        rows = np.array([np.polyfit(dl_c, row, degree) for row in table])
        basis = np.cos(4.0 * np.outer(psi, np.arange(len(psi))))  # basis[j, i] = cos(4 i psi_j)
        harmonics = np.linalg.solve(basis, rows)
        return cls(harmonics=harmonics, rows=rows, psi=np.asarray(psi, dtype=float))

    def derivative(self) -> DirectionalPolynomial:
        """d f / d dl_c, in the same form."""
        return DirectionalPolynomial(
            harmonics=np.array([np.polyder(p) for p in self.harmonics]),
            rows=np.array([np.polyder(p) for p in self.rows]),
            psi=self.psi,
        )

    def __call__(self, dl_c: Any, psi: Any, cos: Callable[[Any], Any] = np.cos) -> Any:
        """Evaluate on numpy arrays (broadcast) or, with ``cos=casadi.cos``, on CasADi symbols."""
        # cos(4 i psi) = T_i(cos 4 psi) (Chebyshev): one cosine for every harmonic.
        x = cos(4.0 * psi)
        t_prev, t_i = 1.0, x
        total = _horner(self.harmonics[0], dl_c)
        for coeffs in self.harmonics[1:]:
            total = total + t_i * _horner(coeffs, dl_c)
            t_prev, t_i = t_i, 2.0 * x * t_i - t_prev
        return total

    def row(self, j: int, dl_c: Any) -> Any:
        """The least-squares fit of table row j at dl_c."""
        return _horner(self.rows[j], dl_c)


def _horner(coeffs: np.ndarray, x: Any) -> Any:
    acc = 0.0 * x + float(coeffs[0])
    for c in coeffs[1:]:
        acc = acc * x + float(c)
    return acc


@dataclass(frozen=True)
class BendingCoefficients:
    """v (rad/mm^2) and k (sqrt(mm)) as functions of (dl_c, psi), fitted from the tables."""

    v: DirectionalPolynomial
    k: DirectionalPolynomial
    dl_c: np.ndarray
    blend_below: float

    @classmethod
    def from_tables(cls, tables: CoefficientTables) -> BendingCoefficients:
        psi = np.asarray(tables.psi)
        dl_c = np.asarray(tables.dl_c)
        return cls(
            v=DirectionalPolynomial.fit(psi, dl_c, np.asarray(tables.v), tables.v_degree),
            k=DirectionalPolynomial.fit(psi, dl_c, np.asarray(tables.k), tables.k_degree),
            dl_c=dl_c,
            blend_below=tables.blend_below,
        )
