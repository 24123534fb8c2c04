"""A confusion matrix as a PNG, with nothing but the standard library (zlib + struct).

    write_png(path, confusion)    # rows = true class, columns = predicted class

Each cell's colour is the row-normalised count (white = 0, dark blue = the whole row); class
indices label both axes in a 3x5 pixel font.
"""
import struct
import zlib

CELL = 24
MARGIN = 40
DIGITS = {  # 3x5 bitmaps, rows top to bottom
    "0": ["111", "101", "101", "101", "111"], "1": ["010", "110", "010", "010", "111"],
    "2": ["111", "001", "111", "100", "111"], "3": ["111", "001", "111", "001", "111"],
    "4": ["101", "101", "111", "001", "001"], "5": ["111", "100", "111", "001", "111"],
    "6": ["111", "100", "111", "101", "111"], "7": ["111", "001", "010", "010", "010"],
    "8": ["111", "101", "111", "101", "111"], "9": ["111", "101", "111", "001", "111"],
}


def _text(img, x, y, s, scale=2):
    for k, ch in enumerate(s):
        for r, row in enumerate(DIGITS[ch]):
            for c, bit in enumerate(row):
                if bit == "1":
                    for dy in range(scale):
                        for dx in range(scale):
                            img[y + r * scale + dy][x + (k * 4 + c) * scale + dx] = (0, 0, 0)


def render(conf):
    n = len(conf)
    w = h = MARGIN + n * CELL + 4
    img = [[(255, 255, 255)] * w for _ in range(h)]
    for i, row in enumerate(conf):
        total = max(1, sum(row))
        for j, v in enumerate(row):
            f = v / total
            colour = (int(255 - 225 * f), int(255 - 180 * f), int(255 - 60 * f))
            for y in range(MARGIN + i * CELL + 1, MARGIN + (i + 1) * CELL):
                for x in range(MARGIN + j * CELL + 1, MARGIN + (j + 1) * CELL):
                    img[y][x] = colour
        _text(img, 4, MARGIN + i * CELL + 7, str(i))  # true class, left
        _text(img, MARGIN + i * CELL + 4, 12, str(i))  # predicted class, top
    return img


def write_png(path, conf):
    img = render(conf)
    h, w = len(img), len(img[0])
    raw = b"".join(b"\x00" + bytes(v for px in row for v in px) for row in img)

    def chunk(kind, data):
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)

    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
    png += chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b"")
    with open(path, "wb") as f:
        f.write(png)
