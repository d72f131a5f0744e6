"""Fitting and training the priors (their use in mapping lives in scrpriors.mapping)."""
