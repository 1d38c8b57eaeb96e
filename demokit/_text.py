"""Words for counts in what demokit prints."""

from __future__ import annotations


def counted(n: int, word: str, plural: str | None = None) -> str:
    """``n`` and ``word``, in the plural unless ``n`` is 1.

    >>> counted(1, "episode"), counted(3, "episode"), counted(0, "entry", "entries")
    ('1 episode', '3 episodes', '0 entries')
    """
    return f"{n} {word if n == 1 else (plural or word + 's')}"
