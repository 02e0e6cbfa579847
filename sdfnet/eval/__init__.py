"""Scoring: ConvONet's metrics between meshes (``metrics``) and the classical baselines that
reconstruct without a prior (``baselines``)."""
