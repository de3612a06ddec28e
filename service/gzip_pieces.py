"""One gzip stream assembled from pieces compressed once: for responses built from cached parts.

A session's stimulus bundle is the concatenation of clips that are each compressed once and
cached; compressing the concatenation per request would cost ~15 ms of CPU for 12 clips. Each
piece is a run of raw deflate blocks ending in a full flush (byte-aligned, no final block, no
dependence on what came before), so pieces can follow each other in any order inside one
deflate stream. A gzip member around them needs the CRC-32 of the whole text, which is
combined from the pieces' own CRCs: appending ``n`` bytes to a text maps its CRC through a
linear function of GF(2)^32 (``crc32(Z, c) ^ crc32(Z, 0)`` for ``n`` zero bytes ``Z``), whose
images of the 32 unit vectors each piece keeps. The result is one ordinary gzip member that
any decoder reads (RFC 1952), not several concatenated members, which some clients (httpx)
silently stop reading after the first.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = ["DeflatePiece", "assemble_gzip", "deflate_piece"]

# ID1 ID2, CM=deflate, no flags, MTIME=0 (the same bytes every time), XFL=0, OS=255 (unknown).
_GZIP_HEADER = b"\x1f\x8b\x08\x00\x00\x00\x00\x00\x00\xff"
# An empty final block with fixed Huffman codes: BFINAL=1, BTYPE=01, end-of-block.
_FINAL_BLOCK = b"\x03\x00"


@dataclass(frozen=True)
class DeflatePiece:
    """``data`` compressed as full-flushed raw deflate blocks, with what gzip needs of it."""

    deflated: bytes
    crc: int
    length: int
    # The CRC shift over this piece's length: the image of each unit vector 1 << i.
    shift: tuple[int, ...]


def deflate_piece(data: bytes, level: int = 6) -> DeflatePiece:
    """Compress ``data`` as a piece that can sit anywhere in an assembled stream."""
    compressor = zlib.compressobj(level, zlib.DEFLATED, -zlib.MAX_WBITS)
    deflated = compressor.compress(data) + compressor.flush(zlib.Z_FULL_FLUSH)
    zeros = bytes(len(data))
    base = zlib.crc32(zeros, 0)
    shift = tuple(zlib.crc32(zeros, 1 << bit) ^ base for bit in range(32))
    return DeflatePiece(deflated, zlib.crc32(data), len(data), shift)


def _combine(crc: int, piece: DeflatePiece) -> int:
    """The CRC-32 of ``text + piece's data`` from ``crc``, the CRC of ``text``."""
    shifted = 0
    bit = 0
    while crc:
        if crc & 1:
            shifted ^= piece.shift[bit]
        crc >>= 1
        bit += 1
    return shifted ^ piece.crc


def assemble_gzip(pieces: Sequence[DeflatePiece]) -> bytes:
    """One gzip member whose content is the pieces' data, in order."""
    crc = 0
    length = 0
    for piece in pieces:
        crc = _combine(crc, piece)
        length += piece.length
    trailer = struct.pack("<II", crc, length & 0xFFFFFFFF)
    return b"".join([_GZIP_HEADER, *(p.deflated for p in pieces), _FINAL_BLOCK, trailer])
