"""Loading runs from CSV, NPZ and MATLAB files, with strict validation."""
