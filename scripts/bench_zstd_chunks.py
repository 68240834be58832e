#!/usr/bin/env python3
"""Times zstd alone on an MCAP file's chunks: every zstd chunk's records
decompressed by libzstd (python-zstandard, one call a chunk, the output
size from the chunk header), the floor for any reader of the file. Prints
the best of --repeat runs.

    .venv/bin/python scripts/bench_zstd_chunks.py FILE.mcap|BAG_DIR [--repeat 5]
"""

from __future__ import annotations

import argparse
import struct
import time
from pathlib import Path

import zstandard

MAGIC = b"\x89MCAP0\r\n"


def chunks(data: bytes) -> list[tuple[bytes, int]]:
    assert data[:8] == MAGIC, "not an MCAP file"
    out, i = [], 8
    while i + 9 <= len(data):
        op, n = data[i], struct.unpack_from("<Q", data, i + 1)[0]
        body = data[i + 9 : i + 9 + n]
        if op == 0x06:
            size = struct.unpack_from("<Q", body, 16)[0]
            clen = struct.unpack_from("<I", body, 28)[0]
            comp = body[32 : 32 + clen].decode()
            at = 32 + clen
            rlen = struct.unpack_from("<Q", body, at)[0]
            if comp == "zstd":
                out.append((bytes(body[at + 8 : at + 8 + rlen]), size))
        if op == 0x02:
            break
        i += 9 + n
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("path", type=Path)
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args()
    p = a.path if a.path.is_file() else next(a.path.glob("*.mcap"))
    cs = chunks(p.read_bytes())
    d = zstandard.ZstdDecompressor()
    best = float("inf")
    for _ in range(a.repeat):
        t = time.perf_counter()
        total = 0
        for c, size in cs:
            total += len(d.decompress(c, max_output_size=size))
        best = min(best, time.perf_counter() - t)
    print(f"zstd alone: {len(cs)} chunks, {total} bytes out, best {best:.4f} s of {a.repeat}")


if __name__ == "__main__":
    main()
