"""Observation parity with training: reference logs and the term-by-term comparison."""
