"""Fourier-coefficient identification on a sum of sines (Eqs. 2-4). CONTRACT in DEVPLAN.md."""
