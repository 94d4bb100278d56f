"""Errors of the graph, search, navigation and planning service (all :class:`RevindError` subclasses)."""

from __future__ import annotations

from datatools.errors import DatasetError, InputError


class GraphError(DatasetError):
    """A graph directory is missing or malformed, or a graph cannot be built from the inputs given."""


class QueryError(InputError):
    """A plan query that cannot be answered as asked: bad coordinates, an image that does not decode, ..."""


class NoRouteError(QueryError):
    """Start and goal are both on the graph but no directed path joins them."""
