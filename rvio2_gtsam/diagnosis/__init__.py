"""Diagnosis: compare a fitted model with the measurements, test every physical effect
of CONVENTIONS §5 the model does not hold, name the one that explains the data, add it, refit."""
