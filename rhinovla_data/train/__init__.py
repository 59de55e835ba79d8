"""Training data: mixtures, power-law sampling, normalization and the loader (no writer code)."""
