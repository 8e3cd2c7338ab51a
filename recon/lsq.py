"""One least-squares fit for every pose and shape fit in the project: a subset of a parameter
vector solved by SciPy's trust-region least squares, with a forward-difference Jacobian taken in
one batched call of the residual function, on one BLAS thread."""
from __future__ import annotations

from typing import Callable

import numpy as np
from scipy.optimize import least_squares
from threadpoolctl import threadpool_limits


def fit_subset(residuals: Callable[[np.ndarray], np.ndarray], x: np.ndarray, cols, lower=None, upper=None, *,
               eps: float = 1e-5, loss: str = "linear", f_scale: float = 1.0, max_nfev: int = 30,
               method: str = "trf") -> np.ndarray:
    """Minimise ``sum(rho(residuals(X)[0] ** 2))`` over ``x[cols]``, the other entries held.

    ``residuals`` is batched: an (N, n) array of parameter vectors gives (N, m) residuals. The
    Jacobian's N = len(cols) + 1 rows are one call (the point and each column stepped by
    ``eps``). ``lower``/``upper``: (n,) bounds or None. Returns the whole (n,) vector."""
    x = np.asarray(x, dtype=np.float64).copy()
    cols = np.asarray(cols, dtype=int)
    lo = -np.inf * np.ones(len(cols)) if lower is None else np.asarray(lower, float)[cols]
    hi = np.inf * np.ones(len(cols)) if upper is None else np.asarray(upper, float)[cols]
    x0 = np.clip(x[cols], lo, hi)

    def full(v, n=1):
        X = np.repeat(x[None], n, axis=0)
        X[:, cols] = v
        return X

    def fun(v):
        return residuals(full(v))[0]

    def jac(v):
        X = full(v, len(cols) + 1)
        X[1:, cols] += np.eye(len(cols)) * eps
        R = residuals(X)
        return ((R[1:] - R[0]) / eps).T

    # one BLAS thread: the trust region's SVD of a tall, narrow Jacobian runs 3-20 times slower on
    # OpenBLAS's threads than on one (more so when other work shares the cores)
    with threadpool_limits(limits=1, user_api="blas"):
        res = least_squares(fun, x0, jac=jac, bounds=(lo, hi), loss=loss, f_scale=f_scale, max_nfev=max_nfev,
                            x_scale="jac", method=method)
    x[cols] = res.x
    return x
