"""Matching an error message whole in ``pytest.raises(..., match=...)``."""
from __future__ import annotations

import re


def exact(message: str) -> str:
    """A ``match=`` pattern that accepts ``message`` itself and nothing longer or shorter."""
    return f"^{re.escape(message)}$"
