"""Neural networks: the ACE encoder and the scene coordinate regression head."""
