"""`pretrain-encoder`: training our own scene-agnostic encoder on procedural rooms and photographs."""
