"""Per-rank and per-chunk figures on a terminal at any scale: listed in full while they fit a
line or a screen, summarised past that (min, median, max, and the worst by name), the full
lists being in the JSON (plan --json, the report)."""

from __future__ import annotations

import numpy as np

LISTED_RANKS = 16   # a line of 16 figures fits a terminal; more are summarised
LISTED_ROWS = 24    # table rows that fit a screen with the lines around them
WORST = 3           # the worst ranks named in a summary
WIDTH = 100         # prose folded to this many characters


def figures(values, names, unit: str, fmt: str = "{:.0f}", worst_is="highest",
            listed: int = LISTED_RANKS) -> str:
    """``values`` (one per name) as a list while there are at most ``listed``, else as
    'min, median, max' with the WORST highest (or lowest) named."""
    values = list(values)
    if len(values) <= listed:
        return f"{' '.join(fmt.format(v) for v in values)} {unit}"
    order = np.argsort(values, kind="stable")
    ranked = order[::-1] if worst_is == "highest" else order
    named = ", ".join(f"{names[i]} {fmt.format(values[i])}" for i in ranked[:WORST])
    return (f"min {fmt.format(min(values))}, median {fmt.format(float(np.median(values)))}, "
            f"max {fmt.format(max(values))} {unit} over {len(values)} ({worst_is}: {named})")


def rows_to_show(keys, listed: int = LISTED_ROWS) -> tuple[list[int], int]:
    """The indices of the rows a table shows, the largest ``keys`` first where there are more
    than ``listed`` (in their own order otherwise), and how many it leaves out."""
    keys = list(keys)
    if len(keys) <= listed:
        return list(range(len(keys))), 0
    shown = sorted(np.argsort(keys, kind="stable")[::-1][:listed].tolist())
    return shown, len(keys) - listed
