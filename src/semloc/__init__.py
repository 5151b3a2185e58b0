"""semloc: indoor place recognition from dense semantic labels.

The stable Python API (the README's "Python API" section runs it):

>>> import semloc
>>> place, _ = semloc.describe_cloud(points, labels, scan="kitchen-b")  # doctest: +SKIP
>>> with semloc.PlaceDatabase.open("places.db", create=True) as db:   # doctest: +SKIP
...     db.add([place], clouds={place.scan: (points, labels)})
...     match = db.match(query, semloc.Matcher("default"), query_cloud=cloud)
...     match.place, match.pose

- :func:`describe_cloud` / :func:`describe_scan`: a labelled cloud (or a scan folder)
  as a :class:`ScanDescription` (objects, BoSW, BoSWP, object graph).
- :class:`PlaceDatabase`: open or create a database, ``add`` scans (with their
  labelled clouds), ``match`` a place -> :class:`Match` (``query`` gives its JSON).
- :class:`Matcher` with its :class:`MatchConfig` tree and :data:`PRESETS`
  (``paper``, ``default``, ``graph``, ``partial``); :class:`ListStore` matches against scans held
  in memory (any :class:`CandidateStore` will do).
- :func:`prepared_cloud`: a labelled cloud reduced as the database stores it, for the
  query side.

Names are imported on first use, so ``import semloc`` stays light.
"""

from __future__ import annotations

from ._lazy import lazy_exports

__version__ = "0.1.0"

_EXPORTS = {
    "describe_cloud": "semloc.describe",
    "describe_scan": "semloc.describe",
    "DescribeConfig": "semloc.describe",
    "ScanDescription": "semloc.types",
    "Place": "semloc.types",
    "Objects": "semloc.types",
    "PlaceDatabase": "semloc.database",
    "prepared_cloud": "semloc.database",
    "PlaceIndex": "semloc.matching.index",
    "Matcher": "semloc.matching.matcher",
    "Match": "semloc.matching.matcher",
    "CandidateStore": "semloc.matching.matcher",
    "ListStore": "semloc.matching.matcher",
    "MatchConfig": "semloc.matching.config",
    "PRESETS": "semloc.matching.config",
    "get_preset": "semloc.matching.config",
    "LabelledCloud": "semloc.matching.icp",
    "SemlocError": "semloc.errors",
}

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, globals(), _EXPORTS)
