"""Reconstruction from unposed images: ACE0's loop of seeding, mapping rounds with pose and
focal refinement, registration, and a final refit."""
