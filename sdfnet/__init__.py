"""sdfnet: shape reconstruction from partial observations with a learned signed-distance prior.

Stages, in data-flow order (each group imports only itself and the groups before it):
``errors`` → ``config`` → ``io`` → ``runtime`` → ``frame`` → ``geometry`` → ``shapes`` →
``sensing`` → ``data`` → ``prior`` → ``fit`` → ``eval`` → ``viz`` → ``pipelines`` → ``bench`` → ``cli``.

- ``config``: every setting and its default, as checked dataclasses (the CLI is generated from them).
- ``io``: files in and out, written atomically; ``runtime``: devices and CPU threads.
- ``frame``: the dataset frame (+y up, the floor, the cube) and the field protocol.
- ``geometry``: mesh checks and cleaning, exact signed distance (libigl), marching cubes.
- ``shapes``: procedural CSG families (manifold3d), one module per family.
- ``sensing``: camera files and depth captures, virtual scans, per-pixel evidence, segmentation.
- ``data``: sampling meshes into point/SDF pairs, datasets, scenes, importing a user's meshes.
- ``prior``: the decoder and its latent codes, training, the point encoder.
- ``fit``: constraints from an observation, the latent fit, pose search, decoder adaptation.
- ``eval``: metrics (ConvONet's protocol) and classical baselines; ``viz``: pyvista views.
- ``pipelines``: end to end: a cloud, a capture, an unknown pose, a scene, the time budget, the demo.
- ``bench``: ``sdfnet bench`` (speed against error) and its report; ``cli``: the ``sdfnet`` verbs.

A *field* is any callable mapping ``points : (n, 3) float`` to ``sdf : (n,) float``
(negative inside). Analytic shapes, meshes and a decoder bound to a latent code all are fields.
"""

__version__ = "0.1.0"
