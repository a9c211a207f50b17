"""Reading the comma-separated lists of integers that command-line flags take
(``--test-sizes 15,28,49``, ``--by-distance 1,5,10``): one parser, one error naming the flag
and the value. Imports nothing of the library, so a command's ``--help`` stays fast."""

from __future__ import annotations


def int_list(flag: str, text: str, minimum: int | None = None) -> tuple[int, ...]:
    """``"15,28"`` -> ``(15, 28)``, spaces around an entry allowed.

    Raises one ValueError naming ``flag`` and ``text`` when the list is empty, an entry is
    not an integer, or an entry is below ``minimum`` (when given)."""
    parts = [part.strip() for part in str(text).split(",")]
    try:
        values = tuple(int(part) for part in parts)
    except ValueError:
        raise ValueError(f"{flag} {text!r}: give comma-separated integers such as 15,28") from None
    if minimum is not None:
        low = [v for v in values if v < minimum]
        if low:
            raise ValueError(f"{flag} {text!r}: every entry must be at least {minimum}, "
                             f"got {', '.join(map(str, low))}")
    return values
