"""Goal-conditioned IQL per reward (ReViND): sampler, networks, losses, training and the run API."""
