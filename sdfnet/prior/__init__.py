"""The learned prior: the conditional SDF decoder and its auto-decoded codes (``model``), its
training (``train``), and the point encoder that proposes a code in one pass (``encoder``)."""
