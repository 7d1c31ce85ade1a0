"""User training costs for tests (loaded as "usercosts:<name>")."""

import numpy as np


def abs_first(x, u):
    """c(x, u) = |u_0|, one state at a time (the DESIGN §3 form)."""
    return abs(float(u[0]))


def batch_energy(x, u):
    """||u||² for a batch: declared vectorized."""
    return np.sum(u**2, axis=1)


batch_energy.vectorized = True


def not_a_number(x, u):
    return "cheap"
