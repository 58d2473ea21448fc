"""Loads EXRs through Blender's image loader and prints mean ratio and relMSE vs noise floor.
usage: python compare.py L1.exr L2.exr C1.exr C2.exr [mask=normalmap]"""
import bpy, sys, numpy as np, math
def load(p):
    im = bpy.data.images.load(p)
    w, h = im.size
    a = np.array(im.pixels[:], dtype=np.float64).reshape(h, w, im.channels)[::-1, :, :3]
    return a
L1, L2, C1, C2 = (load(p) for p in sys.argv[1:5])
lum = lambda a: a @ np.array([0.2126, 0.7152, 0.0722])
def relmse(a, b):
    return float(np.mean((a - b) ** 2 / (b ** 2 + 1e-2)))
L, C = 0.5 * (L1 + L2), 0.5 * (C1 + C2)
print("mean lodestar %.4f cycles %.4f ratio %.4f" % (lum(L).mean(), lum(C).mean(), lum(L).mean() / lum(C).mean()))
# relMSE of the averaged images against each other vs the floor from the two seeds of each
r = relmse(L, C)
floor = 0.25 * (relmse(L1, L2) + relmse(C1, C2))  # var of a 2-image mean = var/2; diff of halves has 2 var
print("relMSE(L, C) %.3e  noise floor %.3e  ratio %.2f" % (r, floor, r / max(floor, 1e-30)))
h, w, _ = L.shape
if len(sys.argv) > 5 and sys.argv[5] == "halves":
    for name, sl in [("left", slice(0, w // 2)), ("right", slice(w // 2, w))]:
        print("  %s: lodestar %.4f cycles %.4f ratio %.4f" % (name, lum(L[:, sl]).mean(), lum(C[:, sl]).mean(), lum(L[:, sl]).mean() / lum(C[:, sl]).mean()))
if len(sys.argv) > 5 and sys.argv[5] == "normalmap":
    # Tilt of the mapped normal at each pixel centre (camera straight down from z = 3,
    # yfov 0.7, plane ±1.5, 4 domes per unit of uv, uv = ((x + 1.5)/3, (1.5 − y)/3)).
    half = 3.0 * math.tan(0.35)
    tilt = np.zeros((h, w))
    for j in range(h):
        for i in range(w):
            x = (2 * (i + 0.5) / w - 1) * half; y = (1 - 2 * (j + 0.5) / h) * half
            u, v = (x + 1.5) / 3, (1.5 - y) / 3
            cx = (u * 4) % 1 - 0.5; cy = (v * 4) % 1 - 0.5
            r = math.hypot(cx, cy) / 0.45
            tilt[j, i] = math.degrees(math.asin(min(r, 0.985))) if r < 1 else 0.0
    for lo, hi in [(0, 1), (1, 30), (30, 50), (50, 65), (65, 90)]:
        m = (tilt >= lo) & (tilt < hi)
        if m.sum() == 0: continue
        l, c = lum(L)[m].mean(), lum(C)[m].mean()
        print("  tilt %2d-%2d deg (%4d px): lodestar %.4f cycles %.4f ratio %.3f" % (lo, hi, m.sum(), l, c, l / c))
if len(sys.argv) > 5 and sys.argv[5] == "halves":
    keep = np.ones(w, bool); keep[w // 2 - 4: w // 2 + 4] = False
    r = relmse(L[:, keep], C[:, keep]); f = 0.25 * (relmse(L1[:, keep], L2[:, keep]) + relmse(C1[:, keep], C2[:, keep]))
    print("  without the 8 columns at the backdrop's edge: relMSE %.3e floor %.3e ratio %.2f" % (r, f, r / f))
    col = lambda a: lum(a).mean(axis=0)
    print("  column means near the edge: lodestar", np.round(col(L)[w//2-4:w//2+4], 3), "cycles", np.round(col(C)[w//2-4:w//2+4], 3))
if len(sys.argv) > 5 and sys.argv[5] == "columns":
    col = lambda a: lum(a).mean(axis=0)
    print("  column means lodestar", np.round(col(L)[::4], 4))
    print("  column means cycles  ", np.round(col(C)[::4], 4))
