"""Crossover frequency, phase margin, effective delay, crossover-model fit, rho^2 and Wilcoxon. CONTRACT in DEVPLAN.md."""
