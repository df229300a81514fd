"""Error text for one-line log messages."""
from __future__ import annotations


def first_line(err: BaseException, limit: int = 200) -> str:
    """``"<type>: <first line of the message>"``, the line cut at ``limit`` characters; an
    empty message gives ``"<type>: "`` (compiler errors are often pages long, or empty)."""
    lines = str(err).splitlines()
    return f"{type(err).__name__}: {lines[0][:limit] if lines else ''}"
