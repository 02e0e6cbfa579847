"""Training data: point/SDF samples of a mesh (``sampling``), generated and sampled datasets
(``dataset``), scenes of several objects (``scenes``), and a user's own meshes (``ingest``)."""
