#!/usr/bin/env python3
# SPDX-License-Identifier: MIT
"""Writes the PNG and JPEG fixtures of tests/test_image.cpp with Pillow (python3-pil) and, for
layouts Pillow cannot write (Adam7 interlace, 16-bit RGBA), a minimal PNG writer on zlib.
Run from this directory: /usr/bin/python3 make_fixtures.py"""
import struct
import zlib

from PIL import Image


def rgb8_value(x, y):
    return (10 + 60 * x, 5 + 80 * y, 200 - 30 * x - 40 * y)


def chunk(kind, payload):
    body = kind + payload
    return struct.pack(">I", len(payload)) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)


def raw_png(path, width, height, bit_depth, color_type, samples_per_pixel, pixel, interlace=False):
    """pixel(x, y) -> tuple of samples; every row uses filter type 0 (None)."""
    bps = bit_depth // 8

    def row_bytes(xs, y):
        out = bytearray([0])
        for x in xs:
            for s in pixel(x, y):
                out += s.to_bytes(bps, "big")
        return out

    data = bytearray()
    if not interlace:
        for y in range(height):
            data += row_bytes(range(width), y)
    else:
        passes = [(0, 0, 8, 8), (4, 0, 8, 8), (0, 4, 4, 8), (2, 0, 4, 4), (0, 2, 2, 4), (1, 0, 2, 2), (0, 1, 1, 2)]
        for x0, y0, dx, dy in passes:
            xs = list(range(x0, width, dx))
            if not xs:
                continue
            for y in range(y0, height, dy):
                data += row_bytes(xs, y)
    ihdr = struct.pack(">IIBBBBB", width, height, bit_depth, color_type, 0, 0, 1 if interlace else 0)
    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(bytes(data), 9)) +
                chunk(b"IEND", b""))


def main():
    # 8-bit RGB, 4x3.
    im = Image.new("RGB", (4, 3))
    for y in range(3):
        for x in range(4):
            im.putpixel((x, y), rgb8_value(x, y))
    im.save("rgb8.png")

    # Palette, 4x3, index (x + y) % 4, entry 3 fully transparent (tRNS).
    im = Image.new("P", (4, 3))
    im.putpalette([255, 0, 0, 0, 255, 0, 0, 0, 255, 17, 34, 51])
    for y in range(3):
        for x in range(4):
            im.putpixel((x, y), (x + y) % 4)
    im.save("palette.png", transparency=3)

    # Gray + alpha, 3x2: L = 40 * (3y + x), A = 255 - 50x.
    im = Image.new("LA", (3, 2))
    for y in range(2):
        for x in range(3):
            im.putpixel((x, y), (40 * (3 * y + x), 255 - 50 * x))
    im.save("gray_alpha.png")

    # 16-bit gray, 3x2.
    im = Image.new("I;16", (3, 2))
    for i, v in enumerate([0, 1, 255, 256, 4000, 65535]):
        im.putpixel((i % 3, i // 3), v)
    im.save("gray16.png")

    # 8-bit gray, 3x2.
    im = Image.new("L", (3, 2))
    for i, v in enumerate([0, 7, 100, 128, 254, 255]):
        im.putpixel((i % 3, i // 3), v)
    im.save("gray8.png")

    # 1-bit gray, 9x2 (rows cross a byte boundary): 1 where (x + y) % 3 == 0.
    im = Image.new("1", (9, 2))
    for y in range(2):
        for x in range(9):
            im.putpixel((x, y), 255 if (x + y) % 3 == 0 else 0)
    im.save("gray1.png")

    # 8-bit RGBA, 2x2.
    im = Image.new("RGBA", (2, 2))
    im.putdata([(1, 2, 3, 0), (40, 50, 60, 128), (70, 80, 90, 255), (250, 251, 252, 7)])
    im.save("rgba8.png")

    # 16-bit RGBA, 2x2 (colour type 6, depth 16), written by raw_png.
    rgba16 = [(0, 128, 65535, 0), (257, 32896, 32767, 1000), (65280, 65407, 65408, 65535), (1, 2, 3, 4)]
    raw_png("rgba16.png", 2, 2, 16, 6, 4, lambda x, y: rgba16[2 * y + x])

    # Adam7-interlaced 8-bit RGB, 9x7, pixel = (x * 20, y * 30, (x * y) % 256), written by raw_png.
    raw_png("interlaced.png", 9, 7, 8, 2, 3, lambda x, y: (x * 20, y * 30, (x * y) % 256), interlace=True)

    # JPEGs: 16x16 with four flat 8x8 quadrants (flat blocks decode almost exactly).
    quad = [[(200, 30, 30), (30, 200, 30)], [(30, 30, 200), (128, 128, 128)]]
    im = Image.new("RGB", (16, 16))
    for y in range(16):
        for x in range(16):
            im.putpixel((x, y), quad[y // 8][x // 8])
    im.save("baseline.jpg", quality=95, subsampling=0)
    im.save("progressive.jpg", quality=90, subsampling=0, progressive=True)

    # Grayscale JPEG 16x8: left half 50, right half 180.
    im = Image.new("L", (16, 8))
    for y in range(8):
        for x in range(16):
            im.putpixel((x, y), 50 if x < 8 else 180)
    im.save("gray.jpg", quality=95)

    # CMYK JPEG 16x8 (Pillow writes an Adobe APP14 marker and inverted samples): left half
    # C=0 M=255 Y=255 K=0 (red), right half K=128 only (gray 127).
    im = Image.new("CMYK", (16, 8))
    for y in range(8):
        for x in range(16):
            im.putpixel((x, y), (0, 255, 255, 0) if x < 8 else (0, 0, 0, 128))
    im.save("cmyk.jpg", quality=95)


if __name__ == "__main__":
    main()
