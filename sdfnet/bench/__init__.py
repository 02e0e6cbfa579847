"""``sdfnet bench``: reconstruct held-out scans with a sweep of settings and classical baselines
(``sweep``), and write the tables and figures (``report``)."""
