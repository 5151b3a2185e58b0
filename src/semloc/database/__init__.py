"""The place database: every known scan in one SQLite file (format ``semloc-db/2``).

:mod:`~semloc.database.codec` encodes records (byte planes; labelled clouds),
:mod:`~semloc.database.arrays` holds batches of scans as flat arrays, and
:mod:`~semloc.database.store` is the SQLite store, which a query reads through the
:class:`~semloc.matching.matcher.CandidateStore` protocol.
"""

from .arrays import DESCRIPTORS, PlaceArrays, derived_counts
from .codec import decode_cloud, decode_objects, decode_sparse, encode_cloud
from .store import (
    CLOUD_VOXEL,
    FORMAT,
    DatabaseStore,
    DescriptorStats,
    PlaceDatabase,
    prepared_cloud,
)

__all__ = [
    "CLOUD_VOXEL",
    "DESCRIPTORS",
    "FORMAT",
    "DatabaseStore",
    "DescriptorStats",
    "PlaceArrays",
    "PlaceDatabase",
    "decode_cloud",
    "decode_objects",
    "decode_sparse",
    "derived_counts",
    "encode_cloud",
    "prepared_cloud",
]
