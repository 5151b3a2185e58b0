"""Baselines semloc is measured against, on the same scans and the same protocol.

- :mod:`.appearance`: DBoW-style image retrieval (ORB, a hierarchical k-means vocabulary,
  tf-idf with an inverted index, a ratio test and an optional RANSAC check), the way
  appearance-based loop closure (DBoW2, RTAB-Map) recognises places;
- :mod:`.scancontext`: Scan Context of the registered cloud (geometry only);
- :mod:`.oracle`: the default decision on the ground-truth labels (the ceiling better
  segmentation would reach).

:mod:`.evaluate` runs them leave-one-out and returns the same per-query outcomes
(:class:`semloc.evaluate.protocol.QueryOutcome`) the semantic methods produce.
"""

BASELINES = ("appearance", "geometry", "oracle")
