""""Did you mean" for an unknown name in a file or on the command line: one rule everywhere."""

from __future__ import annotations

import difflib
from collections.abc import Iterable

#: how alike a name must be to be suggested (difflib's ratio, 0 to 1)
CLOSENESS = 0.5


def did_you_mean(word: str, allowed: Iterable[str]) -> str:
    """`` (did you mean 'x'?)`` for the closest name of ``allowed`` to ``word`` (difflib's
    ratio at least :data:`CLOSENESS`, else the first name that starts with ``word`` or that
    ``word`` starts with), or ``""`` when none is close."""
    names = list(allowed)
    close = difflib.get_close_matches(word, names, n=1, cutoff=CLOSENESS)
    if not close:
        close = [a for a in names if a.startswith(word) or word.startswith(a)][:1]
    return f" (did you mean {close[0]!r}?)" if close else ""
