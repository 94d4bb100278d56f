"""Topological graphs from value functions, search, closed-loop navigation and the planning service.

``build`` (Alg. 3: nodes, candidate pairs, edges, costs; ``prune``), ``storage`` (the graph directory, typed,
and CSR loading), ``provenance`` (the graph's run, dataset and synthetic world), ``search`` (joining start
and goal, Dijkstra, the :class:`~planner.graph.plan.Plan`), ``service`` (FastAPI), ``cli`` (``revind graph
build``, ``plan``, ``serve``; it mounts ``navigate``). ``model`` states what the graph needs from a trained
run. The closed loop (Alg. 2) is :mod:`planner.navigation`.
"""
