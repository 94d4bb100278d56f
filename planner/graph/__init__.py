"""Topological graphs from value functions, search, closed-loop navigation and the planning service.

``build`` (Alg. 3: nodes, candidate pairs, edges, costs; ``prune``), ``storage`` (the graph directory and
CSR loading), ``search`` (joining start and goal, Dijkstra, the :class:`~planner.graph.plan.Plan`),
``navigate`` (Alg. 2 in the synthetic world), ``service`` (FastAPI), ``cli`` (``revind graph build``,
``plan``, ``navigate``, ``serve``). ``model`` states what the graph needs from a trained run.
"""
