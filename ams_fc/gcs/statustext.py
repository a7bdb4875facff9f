"""STATUSTEXT's text: ASCII only, and MAVLink 2's chunking of texts over 50 bytes."""

from __future__ import annotations

import unicodedata

__all__ = ["statustext_chunks"]

# STATUSTEXT.text is a MAVLink char[]: pymavlink decodes it as ASCII, QGC as Latin-1, so
# the FC sends ASCII only. The project's messages use a few symbols; they get spellings.
_ASCII_SPELLINGS = str.maketrans({
    "≤": "<=", "≥": ">=", "²": "^2", "³": "^3", "µ": "u", "°": "deg", "−": "-", "×": "x",
    "→": "->", "…": "...", "ψ": "psi", "θ": "theta", "φ": "phi", "ζ": "zeta", "τ": "tau",
    "ω": "omega", "δ": "delta", "σ": "sigma", "Δ": "Delta",
})  # fmt: skip


def _ascii(text: str) -> bytes:
    """``text`` in ASCII: known symbols spelled out, accents dropped, anything else '?'."""
    decomposed = unicodedata.normalize("NFKD", text.translate(_ASCII_SPELLINGS))
    kept = "".join(c for c in decomposed if not unicodedata.combining(c))
    return kept.encode("ascii", "replace")


def statustext_chunks(text: str, size: int) -> list[bytes]:
    """``text`` (as ASCII) in chunks of ``size`` bytes for MAVLink 2's chunked STATUSTEXT.

    A receiver ends a chunked text at the first chunk shorter than 50 bytes, so a text
    whose last chunk is exactly 50 bytes gets an empty chunk after it.
    """
    data = _ascii(text)
    chunks = [data[i : i + size] for i in range(0, len(data), size)] or [b""]
    if len(chunks) > 1 and len(chunks[-1]) == size:
        chunks.append(b"")
    return chunks
