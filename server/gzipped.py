"""A body stored gzip-compressed, sent as it is (Content-Encoding: gzip) to a client that takes
gzip, as every browser does, and decompressed for one that does not."""

from __future__ import annotations

import gzip

from fastapi.responses import Response


def gzipped_response(
    packed: bytes, accept_encoding: str, media_type: str = "application/json"
) -> Response:
    headers = {"Vary": "Accept-Encoding"}
    if accepts_gzip(accept_encoding):
        headers["Content-Encoding"] = "gzip"
        return Response(packed, media_type=media_type, headers=headers)
    return Response(gzip.decompress(packed), media_type=media_type, headers=headers)


def accepts_gzip(accept_encoding: str) -> bool:
    """Whether an Accept-Encoding header takes gzip: listed, or *, and not with q=0."""
    for item in accept_encoding.split(","):
        coding, _, params = item.strip().partition(";")
        if coding.strip().lower() in ("gzip", "*"):
            q = params.strip().lower().removeprefix("q=")
            try:
                return float(q) > 0 if q else True
            except ValueError:
                return False
    return False
