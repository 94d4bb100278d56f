"""Rerun recordings of graphs and routes, and what ``revind viz`` runs (:mod:`planner.viz.commands`).

A graph recording holds, per graph directory ``<g>`` and reward ``<r>`` (all static: a graph has no time)::

    graph/<g>/<r>                 GraphNodes + GraphEdges (directed): the topology, for a graph view
    map/<g>/nodes                 GeoPoints: the nodes at their GPS positions
    map/<g>/<r>/edges             GeoLineStrings: one per edge, coloured by its cost per step (cost / d)
    map/<g>/<r>/routes/<id>       GeoLineStrings: the route of one --plan pair under <r> (ids R1, R2, ...)
    overhead/<g>/image            EncodedImage: the overhead map of the synthetic world <g> was built in
    overhead/<g>/<r>/routes       LineStrips2D: the same routes in the overhead map's pixels, labelled by id
    routes                        TextDocument: the table of routes (id, length, true grass/sunny fractions)

The modules: :mod:`~planner.viz.recording` (:func:`log_graphs`, the whole recording), :mod:`~planner.viz.routes`
(planning the pairs, the routes table), :mod:`~planner.viz.log` (graph, edges and routes),
:mod:`~planner.viz.overhead` (the synthetic world's overhead map), :mod:`~planner.viz.layout` (the default
blueprint and why it looks as it does), :mod:`~planner.viz.provenance` (the synthetic world behind a graph).
"""

from planner.viz.recording import GraphRecordingSummary, log_graphs
from planner.viz.routes import RouteSummary, plan_routes, routes_table

__all__ = ["GraphRecordingSummary", "RouteSummary", "log_graphs", "plan_routes", "routes_table"]
