"""Planning over the product Σ̂ ⊗ A_φ (Alg. 3): the DP and its helpers."""

from nsverify.planning.dp import DPResult, dp_plan, initial_values
from nsverify.planning.product import label_successors, task_dfa

__all__ = ["DPResult", "dp_plan", "initial_values", "label_successors", "task_dfa"]
