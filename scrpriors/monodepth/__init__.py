"""Monocular metric depth with uncertainty: a decoder on the shipped encoder, trained on
procedural rooms (and any RGB-D scans given), used as ACE0's seed depth and as a prior."""
