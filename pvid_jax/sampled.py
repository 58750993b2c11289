"""Sampled-data conversion: ZOH H(s) -> G(z) (Eq. 5), the w' transform and nu'. CONTRACT in DEVPLAN.md."""
