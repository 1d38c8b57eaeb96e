"""Episode checksums accumulated batch by batch, as a streaming episode is written.

The result equals :func:`demokit.datasets.core.schema.episode_checksum` of the
whole episode: every array's bytes are hashed as its batches arrive, and the
digests are combined with the metadata at the end.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping

import numpy as np

from demokit.datasets.core._specs import Layout
from demokit.datasets.core.schema import (
    EpisodeMetadata,
    array_digest,
    array_entry,
    combine_checksum,
)


class ChecksumAccumulator:
    """Hashes each array's bytes as batches arrive; combines them at the end."""

    def __init__(self, layout: Layout) -> None:
        self.layout = layout
        self._hashers = {n: hashlib.sha256() for n in layout.specs}
        self._rows = dict.fromkeys(layout.specs, 0)

    def add(self, name: str, rows: np.ndarray) -> None:
        """Hash the next ``rows`` of one array."""
        self.add_batch({name: rows})

    def add_batch(self, batch: Mapping[str, np.ndarray]) -> None:
        """Hash the next rows of each array of ``batch`` (name to rows)."""
        hashers, counts = self._hashers, self._rows
        for name, rows in batch.items():
            hashers[name].update(np.ascontiguousarray(rows).data)  # no copy
            counts[name] += len(rows)

    def result(self, metadata: EpisodeMetadata) -> str:
        rows, hashers = self._rows, self._hashers
        entries = [
            f"{head}{rows[name]}{tail}{hashers[name].hexdigest()};"  # array_entry_parts' form
            for name, head, tail in self.layout.entry_parts()
        ]
        return combine_checksum(entries, metadata)


def arrays_checksum(
    layout: Layout, arrays: Mapping[str, np.ndarray], metadata: EpisodeMetadata
) -> str:
    """:func:`~demokit.datasets.core.schema.episode_checksum` of arrays that follow ``layout``.

    ``arrays`` holds every array of the layout, each of the layout's dtype and row
    shape (decoded from a file or read from the columns cache). The entries' text
    is the layout's, computed once, so a short episode costs a hash per array.
    """
    entries = []
    specs = layout.specs
    for name, head, tail in layout.entry_parts():
        rows = arrays[name]
        digest = array_digest(rows)
        spec = specs[name]
        if rows.dtype == spec.dtype and rows.shape[1:] == spec.shape:
            entries.append(f"{head}{len(rows)}{tail}{digest};")
        else:  # (not the layout's: the entry of what it is)
            entries.append(array_entry(name, rows.dtype, rows.shape, digest))
    return combine_checksum(entries, metadata)
