"""Small dense QPs with daqp, for the inner and the outer loop (pure core).

    min 0.5 x' H x + f' x   s.t.   lower <= [x; A x] <= upper

(the first len(x) bounds are simple bounds on x, the rest bound the rows of A). daqp reads its
arrays as C-contiguous: given a non-contiguous view (e.g. a slice of a larger matrix) it
silently solved another problem and reported it non-convex (exit flag -5), so every array is
made contiguous here (a no-op when it already is).
"""

from __future__ import annotations

import daqp
import numpy as np

#: daqp's exit flags of a solved problem (1: optimal, 2: optimal with soft constraints).
SOLVED = (1, 2)


def solve(hess: np.ndarray, f: np.ndarray, rows: np.ndarray, upper: np.ndarray,
          lower: np.ndarray, sense: np.ndarray) -> tuple[np.ndarray, bool, np.ndarray]:
    """(x, whether daqp solved the QP, the multipliers of the bounds and rows)."""
    x, _, exitflag, info = daqp.solve(*(np.ascontiguousarray(a) for a in
                                        (hess, f, rows, upper, lower, sense)))
    return np.asarray(x, dtype=float), exitflag in SOLVED, np.asarray(info["lam"])
