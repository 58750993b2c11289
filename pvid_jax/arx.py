"""ARX least squares (the seed's NIPIP), Table 1 structures 1-8 with the bias B. CONTRACT in DEVPLAN.md."""
