"""Fitting and training the models behind the priors: the Laplace depth prior from depth maps, the
point-cloud diffusion model. The priors themselves, the terms of the mapping loss, are in
scrpriors/mapping/priors.py."""
