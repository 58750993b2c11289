"""Sum-of-sines forcing functions (the seed's Table 2) and detection of the frequencies in a record."""
