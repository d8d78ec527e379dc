"""What both estimators share: the model (effects held), initialization, the measurement schedule."""
