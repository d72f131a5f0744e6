"""Training a scene-specific regression head from posed images (ACE), with priors."""
