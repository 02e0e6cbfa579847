"""End to end, as the verbs run it: a cloud in the model frame (``cloud``), a depth capture
(``capture``), an unknown pose (``posed``), files in and a mesh out (``reconstruct``), a scene of
several objects (``scene``), the time budget (``budget``) and the demo (``demo``)."""
