"""Compares lodestar and Cycles renders of one scene per luminance band, in linear EXR and
through tone-mapped 8-bit PNGs (sRGB transfer, clamp, quantise: the "Standard" view transform).

usage: python3 compare_bands.py L_A.exr C_A.exr L_B.exr C_B.exr [PNG_DIR]

Seeds A and B are independent renders. The bands (< 0.05, 0.05–0.3, > 0.3) are cut on
seed A's mean of both renderers and the ratio is measured on seed B, so pixel noise cannot
select itself into a band (regression to the mean would otherwise make whichever image
defined the bands look darker in the dark band). Pixels that see the world directly in all
four images (exactly 1 or exactly 0) are left out. The noise floor of each ratio is the
spread of the per-pixel ratio over the band (standard error of the band mean).
With PNG_DIR, the four images are also written as 8-bit sRGB PNGs there and compared the same
way after decoding them back to linear, as a comparison on PNG previews would do.
"""
import sys, os, zlib, struct
import numpy as np
from compare_ref import load, lum  # one EXR reader for the scripts here


def srgb_encode(x):
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def srgb_decode(c):
    return np.where(c <= 0.04045, c / 12.92, np.power((c + 0.055) / 1.055, 2.4))


def write_png(path, a):
    q = np.round(srgb_encode(a) * 255).astype(np.uint8)
    h, w, _ = q.shape
    raw = b"".join(b"\x00" + q[y].tobytes() for y in range(h))

    def chunk(t, d):
        c = struct.pack(">I", len(d)) + t + d
        return c + struct.pack(">I", zlib.crc32(t + d) & 0xFFFFFFFF)

    open(path, "wb").write(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
                           + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b""))
    return srgb_decode(q.astype(np.float64) / 255)


BANDS = [(0.0, 0.05), (0.05, 0.3), (0.3, np.inf)]


def report(title, la, ca, lb, cb):
    bg = np.ones(la.shape[:2], bool)
    for im in (la, ca, lb, cb):
        y = lum(im)
        bg &= (np.abs(y - 1.0) < 1e-6) | (y == 0.0)
    keyl = 0.5 * (lum(la) + lum(ca))
    yl, yc = lum(lb), lum(cb)
    print(title)
    print("  all object pixels (%d): lodestar %.5f cycles %.5f ratio %.4f" %
          ((~bg).sum(), yl[~bg].mean(), yc[~bg].mean(), yl[~bg].mean() / yc[~bg].mean()))
    for lo, hi in BANDS:
        m = (~bg) & (keyl >= lo) & (keyl < hi)
        if m.sum() < 4:
            continue
        l, c = yl[m].mean(), yc[m].mean()
        # standard error of the ratio of means from the per-pixel differences
        d = yl[m] - (l / c) * yc[m]
        se = d.std(ddof=1) / np.sqrt(m.sum()) / c
        print("  band %.2f-%s (%5d px): lodestar %.5f cycles %.5f ratio %.4f +- %.4f" %
              (lo, "%.2f" % hi if np.isfinite(hi) else "inf", m.sum(), l, c, l / c, se))


la, ca, lb, cb = (load(p) for p in sys.argv[1:5])
report("linear EXR", la, ca, lb, cb)
if len(sys.argv) > 5:
    d = sys.argv[5]
    os.makedirs(d, exist_ok=True)
    pngs = [write_png(os.path.join(d, n), a) for n, a in
            zip(("lodestar_a.png", "cycles_a.png", "lodestar_b.png", "cycles_b.png"), (la, ca, lb, cb))]
    report("8-bit sRGB PNG, decoded to linear", *pngs)
    # The same through PNG code values read as if they were linear (no decode), as a naive
    # comparison of previews would do; bands then on code/255.
    codes = [np.round(srgb_encode(a) * 255) / 255 for a in (la, ca, lb, cb)]
    report("8-bit sRGB PNG code values (not decoded)", *codes)
