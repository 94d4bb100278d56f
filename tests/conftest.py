"""Session-wide test setup.

Ray starts clusters with token authentication and its driver keeps the first token it loads for the life of
the process, so every Ray cluster a test starts (a local ``ray.init`` or a ``ray start`` cluster of
tests/labelers/ray_cluster.py) shares one token, set here before any of them starts.
"""

import os
import secrets

os.environ.setdefault("RAY_AUTH_TOKEN", secrets.token_hex(32))
