"""Shape inversion from light curves (thesis 2.7-2.13), one step a module."""
