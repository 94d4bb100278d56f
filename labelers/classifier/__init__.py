"""Learned labeler: a small CNN trained on the frames some label set has labelled, applied to every frame.

Training uses only frames whose training label is finite (a person's, or any labeler's), with the
label as a (soft) binary target and a positive-class weight that balances the classes. The labelled
trajectories are split into training and held-out ones (``holdout`` of them, at least one when there
are two or more): neighbouring frames of a trajectory are near-identical, so a random frame split would
leak and overstate accuracy. Held-out accuracy, balanced accuracy, precision, recall and F1 (at
p >= 0.5) go to meta.json. The model that writes the labels is the one those figures describe (it
never saw the held-out trajectories).

Output: ``value`` = the predicted probability, ``confidence`` = max(p, 1 - p), for every frame.

Network (``SmallCnn``): three 3x3 conv + batch-norm + ReLU + 2x2 max-pool stages (16, 32, 64
channels) on the 64x48 BGR view, flattened (the label is about one region of the image, so the
spatial layout is kept), dropout, one linear output: about 44 k parameters.

Reproducible: the set keeps its weights (``classifier.pt``) and the list of frames it was trained and
held out on (``training_frames.csv``: traj_id, step, target, split), with the metrics in meta.json. Those
weights label another dataset unchanged with ``run_classifier_from`` (``revind label classifier
DATASET --name NAME --from OTHER/labels/SET``), and load with ``load_classifier``.

Resumable like every labeler: the trained weights are kept in the set's staging folder, so a killed
run re-run with the same parameters neither retrains nor redoes finished shards.

The package, one job a module:

- :mod:`~labelers.classifier.config`: ``ClassifierConfig``, the hyperparameters;
- :mod:`~labelers.classifier.network`: the CNN, its training, prediction and weights bytes;
- :mod:`~labelers.classifier.evaluation`: the trajectory split and the held-out metrics;
- :mod:`~labelers.classifier.labeler`: ``run_classifier`` (``revind label classifier``);
- :mod:`~labelers.classifier.stored`: a committed set's weights, ``load_classifier`` and
  ``run_classifier_from``.
"""
