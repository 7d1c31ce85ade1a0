"""Nominal dynamics, GP model error, and their Lipschitz bounds."""

from nsverify.dynamics.gp import GPMean, fit_gp, load_residual_data
from nsverify.dynamics.models import Model, build_model, round_up

__all__ = ["GPMean", "Model", "build_model", "fit_gp", "load_residual_data", "round_up"]
