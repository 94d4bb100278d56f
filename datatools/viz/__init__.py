"""Rerun recordings of a dataset: camera, labels, rewards, ground truth, GPS map, odometry, collisions.

One ``log_*`` function per stream; each sends its data in bulk with ``send_columns`` (one call per entity,
the images in batches), never one ``rr.log`` per frame. Two timelines: ``frame`` (the global row index,
continuous over trajectories) and ``time`` (the frame timestamp).

Entity layout (``<traj>`` is the trajectory id)::

    camera                          EncodedImage, every N-th step of each trajectory
    labels/<name>                   Scalars: label value per frame (NaN rows left out)
    ground_truth/<column>           Scalars: synthetic-world truth of a concept a label is about
    rewards/<name>                  Scalars: per-step reward
    collision                       Scalars: 1 at a collision step, 0 elsewhere
    velocity/linear|angular         Scalars: commanded velocities
    map/track                       GeoLineStrings (static): the GPS track, runs coloured by a label
    map/true_track                  GeoLineStrings (static): the noise-free track (synthetic worlds)
    map/collisions                  GeoPoints (static): where collisions happened
    map/robot                       GeoPoints per frame: the robot's GPS position
    odometry/<traj>/path            LineStrips3D (static): the odometry track of one trajectory
    odometry/<traj>/robot           Points3D per frame

The modules: :mod:`~datatools.viz.recording` (:func:`log_dataset`, the whole recording),
:mod:`~datatools.viz.log` (one ``log_*`` per stream), :mod:`~datatools.viz.streams` (the .rrd file, timelines,
bulk senders), :mod:`~datatools.viz.view` (the frames shown), :mod:`~datatools.viz.layout` (the default
blueprint and why it looks as it does), :mod:`~datatools.viz.colors`, :mod:`~datatools.viz.provenance` (a
synthetic world's ground truth), :mod:`~datatools.viz.readback` (:func:`read_recording`, for tests and
notebooks) and :mod:`~datatools.viz.viewer` (opening and stopping a viewer).

Recordings are written to a temporary sibling and renamed into place once complete.
"""

from datatools.viz.colors import colormap, label_colors
from datatools.viz.layout import fit_map_zoom
from datatools.viz.readback import BlueprintView, EntityData, read_blueprint_views, read_recording
from datatools.viz.recording import DatasetRecordingSummary, log_dataset
from datatools.viz.streams import entity_part, recording_file
from datatools.viz.viewer import stop_viewer, view_recording, web_viewer_url

__all__ = [
    "BlueprintView",
    "DatasetRecordingSummary",
    "EntityData",
    "colormap",
    "entity_part",
    "fit_map_zoom",
    "label_colors",
    "log_dataset",
    "read_blueprint_views",
    "read_recording",
    "recording_file",
    "stop_viewer",
    "view_recording",
    "web_viewer_url",
]
