"""Fitting the frozen prior to an observation: constraint rows and their loss (``constraints``),
the latent-code fit and its starts (``latent``), the similarity pose (``pose``), and test-time
adaptation of the decoder's weights (``adapt``)."""
