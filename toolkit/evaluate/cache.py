"""An exact decision cache for LLM policies.

Greedy generation and constrained scoring are deterministic functions of the model, the
adapter, the decoder (and its token budget) and the rendered prompt, so a prompt answered once
(earlier in this step, this episode, or an earlier episode of the run in the same process) is
answered from the cache. Keys are the sha256 of those parts, so any change of model, adapter,
decoder or prompt text misses. The cache never evicts (eviction order would make hits depend
on history); past `max_entries` it stops storing, and it keeps counts for the hit rate.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any, Sequence

MAX_ENTRIES = 1_000_000


class DecisionCache:
    def __init__(self, max_entries: int = MAX_ENTRIES):
        if max_entries < 0:
            raise ValueError("max_entries must be >= 0")
        self.max_entries = max_entries
        self._store: dict[bytes, Any] = {}
        self.lookups = 0
        self.hits = 0

    @staticmethod
    def key(model_key: Sequence[Any], prompt: Sequence[dict[str, str]]) -> bytes:
        """The digest of the model identity (model, adapter, decoder, ...) and the rendered prompt."""
        text = json.dumps([list(model_key), [[m["role"], m["content"]] for m in prompt]], ensure_ascii=False)
        return hashlib.sha256(text.encode()).digest()

    def get(self, key: bytes, default=None):
        return self._store.get(key, default)

    def put(self, key: bytes, value: Any) -> None:
        if key in self._store or len(self._store) < self.max_entries:
            self._store[key] = value

    def count(self, lookups: int, hits: int) -> None:
        self.lookups += lookups
        self.hits += hits

    def __len__(self) -> int:
        return len(self._store)

    def stats(self) -> dict[str, Any]:
        return {"lookups": self.lookups, "hits": self.hits, "entries": len(self._store),
                "hit_rate": self.hits / self.lookups if self.lookups else None}


__all__ = ["DecisionCache"]
