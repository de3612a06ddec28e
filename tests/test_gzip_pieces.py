"""One gzip member assembled from pieces compressed once (service.gzip_pieces).

The reference is the standard library: what gzip and a single-member zlib decoder (as httpx
uses) read back must be the pieces' data, in order, for any pieces and any order.
"""

from __future__ import annotations

import gzip
import zlib

from hypothesis import given, settings
from hypothesis import strategies as st

from service.gzip_pieces import assemble_gzip, deflate_piece

pieces_data = st.lists(st.binary(max_size=3000) | st.sampled_from([b"", b"{", b",", b"]}"]),
                       max_size=8)


def _single_member(data: bytes) -> bytes:
    # What a client that reads one member and stops does (httpx's gzip decoder).
    decoder = zlib.decompressobj(zlib.MAX_WBITS | 16)
    out = decoder.decompress(data)
    assert decoder.eof and decoder.unused_data == b""
    return out


@given(pieces_data, st.integers(min_value=0, max_value=9))
@settings(max_examples=150, deadline=None)
def test_the_assembled_stream_is_one_member_holding_the_pieces_in_order(
    parts: list[bytes], level: int
) -> None:
    assembled = assemble_gzip([deflate_piece(p, level) for p in parts])
    assert gzip.decompress(assembled) == b"".join(parts)
    assert _single_member(assembled) == b"".join(parts)


@given(pieces_data, st.randoms(use_true_random=False))
@settings(max_examples=60, deadline=None)
def test_pieces_compressed_once_serve_any_order_and_repetition(
    parts: list[bytes], rng: object
) -> None:
    pieces = [deflate_piece(p) for p in parts]
    order = list(range(len(pieces))) * 2
    rng.shuffle(order)  # type: ignore[attr-defined]
    assembled = assemble_gzip([pieces[i] for i in order])
    assert _single_member(assembled) == b"".join(parts[i] for i in order)


def test_the_trailer_crc_and_length_are_zlibs() -> None:
    parts = [b"a" * 70_000, bytes(range(256)) * 50, b"", b"z"]
    assembled = assemble_gzip([deflate_piece(p) for p in parts])
    whole = b"".join(parts)
    assert int.from_bytes(assembled[-8:-4], "little") == zlib.crc32(whole)
    assert int.from_bytes(assembled[-4:], "little") == len(whole)
    assert assembled[:3] == b"\x1f\x8b\x08" and assembled[4:8] == b"\x00" * 4  # no time in it


def test_nothing_assembles_to_an_empty_member() -> None:
    assert gzip.decompress(assemble_gzip([])) == b""
