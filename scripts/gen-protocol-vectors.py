#!/usr/bin/env python3
"""Fill the CRC placeholders of tests/vectors/protocol.in into tests/vectors/protocol.txt.

In the template, `*{}` in the LINE column stands for `*` followed by the correct
CRC-16/CCITT-FALSE of the bytes of that line before it (escapes decoded, `\r`
removed, the line being the text after the last `\n` escape or `\x18`).
Everything else is copied as is. The Rust tests re-check every CRC with the
`crc` crate, so this script is a convenience, not an authority.
"""
import re
import sys


def crc16(data: bytes) -> int:
    c = 0xFFFF
    for x in data:
        c ^= x << 8
        for _ in range(8):
            c = ((c << 1) ^ 0x1021) & 0xFFFF if c & 0x8000 else (c << 1) & 0xFFFF
    return c


assert crc16(b"123456789") == 0x29B1


def unescape(s: str) -> bytes:
    out = bytearray()
    i = 0
    while i < len(s):
        ch = s[i]
        if ch == "\\" and i + 1 < len(s):
            n = s[i + 1]
            if n == "n":
                out += b"\n"; i += 2; continue
            if n == "r":
                out += b"\r"; i += 2; continue
            if n == "t":
                out += b"\t"; i += 2; continue
            if n == "\\":
                out += b"\\"; i += 2; continue
            if n == "x":
                out.append(int(s[i + 2:i + 4], 16)); i += 4; continue
        out += ch.encode("latin-1")
        i += 1
    return bytes(out)


def fill(line_col: str) -> str:
    result = ""
    rest = line_col
    while "*{}" in rest:
        pre, rest = rest.split("*{}", 1)
        result += pre
        raw = unescape(result)
        # the current line starts after the last \n or 0x18
        start = max(raw.rfind(b"\n"), raw.rfind(b"\x18")) + 1
        body = raw[start:].replace(b"\r", b"")
        result += "*%04X" % crc16(body)
    return result + rest


def main():
    src, dst = sys.argv[1], sys.argv[2]
    out = []
    for line in open(src, encoding="utf-8"):
        line = line.rstrip("\n")
        if line.startswith("#") or not line.strip():
            out.append(line)
            continue
        cols = line.split("\t")
        if len(cols) != 3:
            sys.exit(f"bad template line (need 3 tab-separated columns): {line!r}")
        cols[1] = fill(cols[1])
        out.append("\t".join(cols))
    open(dst, "w", encoding="utf-8").write("\n".join(out) + "\n")


if __name__ == "__main__":
    main()
