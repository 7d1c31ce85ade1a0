"""nsverify: verified neurosymbolic motion and task planning for BLTL/scLTL tasks.

The package implements Sun & Shoukry, "Neurosymbolic Motion and Task Planning for
Linear Temporal Logic Tasks", with every step made checkable.  See the README and
``docs/`` (spec.md, formats.md, guarantees.md) for the formats and the guarantees.
"""

__version__ = "0.1.0"

__all__ = ["__version__"]
