"""sdfnet: shape reconstruction from partial point clouds with a learned signed-distance prior.

Stages, in data-flow order (each module imports only those before it):
``errors`` → ``config`` → ``files`` → ``runtime`` → ``shapes`` → ``meshes`` → ``distance`` →
``sampling`` → ``capture`` → ``evidence`` → ``segment`` → ``scan`` → ``data`` → ``scenes`` → ``ingest`` → ``model`` → ``train`` → ``amortised`` → ``infer`` → ``pose`` → ``adapt`` → ``extract`` → ``metrics`` →
``baselines`` → ``viz`` → ``pipeline`` → ``objectmap`` → ``report`` → ``bench`` → ``cli``.

A *field* is any callable mapping ``points : (n, 3) float`` to ``sdf : (n,) float``
(negative inside). Analytic shapes, meshes and a decoder bound to a latent code all are fields.
"""

__version__ = "0.1.0"
