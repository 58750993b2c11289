"""Simulated tracking runs with known truth (the embedded default data). CONTRACT in DEVPLAN.md."""
