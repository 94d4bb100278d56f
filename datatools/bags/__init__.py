"""ROS1 / ROS2 bags and MCAP files -> dataset format v1 (``revind convert bag``).

Modules: :mod:`containers` opens any container as one stream of decoded messages, :mod:`messages`
turns ROS messages into numbers and JPEGs, :mod:`topics` picks the topics, :mod:`sync` matches the
streams on the image stamps, selects frames and splits trajectories, :mod:`convert` writes the dataset.
"""
