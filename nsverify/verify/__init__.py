"""The producer side of certification: regions, projection LP, certificates."""

from nsverify.verify.certify import CERTIFICATE_FORMAT, EntryResult, certify_entry, exact_K
from nsverify.verify.projection import LPStatus, Projection, project
from nsverify.verify.regions import Region, enumerate_regions, pattern_at

__all__ = ["CERTIFICATE_FORMAT", "EntryResult", "LPStatus", "Projection", "Region",
           "certify_entry", "enumerate_regions", "exact_K", "pattern_at", "project"]
