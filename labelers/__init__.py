"""Labelers and reward sets on the dataset format: one module per labeler, a bulk engine, reward specs.

- :mod:`labelers.hsv`: ReViND's HSV grass/sunny detectors and any thresholds (``revind label hsv``);
- :mod:`labelers.manual`: labels from CSV or a Label Studio export (``revind label manual``);
- :mod:`labelers.classifier`: a small CNN trained on labelled frames (``revind label classifier``);
- :mod:`labelers.label_studio`: task export and active-learning suggestions (``export-tasks``, ``suggest``);
- :mod:`labelers.specs`, :mod:`labelers.rewards`: reward specs and reward sets (``revind reward``);
- :mod:`labelers.engine`: the per-shard process pool (resumable, atomic, no-op when current);
- :mod:`labelers.report`: coverage and accuracy against ground truth (``revind label report``).
"""
