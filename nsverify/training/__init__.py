"""Formal training of the library (torch only here): batched PPO, Alg. 1/2/4/5."""
