"""Geometry on meshes and fields: mesh checks and cleaning (``meshes``), exact signed distance
(``distance``, libigl), and surface extraction by marching cubes (``extract``, scikit-image)."""
