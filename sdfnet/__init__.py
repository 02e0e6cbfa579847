"""sdfnet: shape reconstruction from partial point clouds with a learned signed-distance prior.

Stages, in data-flow order (each module imports only those before it):
``errors`` → ``config`` → ``files`` → ``runtime`` → ``shapes`` → ``sampling`` → ``scan`` →
``data`` → ``model`` → ``train`` → ``infer`` → ``extract`` → ``metrics`` → ``baselines`` →
``viz`` → ``pipeline`` → ``report`` → ``bench`` → ``cli``.

A *field* is any callable mapping ``points : (n, 3) float`` to ``sdf : (n,) float``
(negative inside). Analytic shapes, meshes and a decoder bound to a latent code all are fields.
"""

import os as _os

# Before torch loads (OpenMP reads this once): waiting threads sleep instead of spinning on cores
# other processes need. See sdfnet/runtime.py; SDFNET_THREADS=torch or an explicit value opts out.
if _os.environ.get("SDFNET_THREADS", "") != "torch":
    _os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

__version__ = "0.1.0"
