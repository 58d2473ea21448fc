"""Compares a long lodestar render (a reference) with two Cycles seeds when the lodestar seeds
have different sample counts: mean ratio, relMSE of lodestar against Cycles' two-seed mean,
and what that relMSE would be from noise alone (each renderer's floor, from its own seed
pair), over the image and per luminance band.

usage: python3 compare_ref.py L1.exr N1 L2.exr N2 C1.exr C2.exr
       python3 compare_ref.py L.exr C.exr     (one image each: the mean ratio and its ±)
  L1 (N1 spp) is the lodestar image compared (e.g. glossy_room_reference.exr, 8192 spp);
  L2 (N2 spp) another lodestar seed, used only for L1's noise floor and to cut the bands;
  C1, C2 two Cycles seeds of equal spp, compared as their mean C = (C1 + C2) / 2.

relMSE(a, b) = mean over pixels and channels of (a − b)² / (b² + 0.01), as compare.py.
Noise floors, per pixel and channel: Var[L1] = (L1 − L2)² · N2 / (N1 + N2) (unbiased, since
E[(L1 − L2)²] = σ²/N1 + σ²/N2), Var[C] = (C1 − C2)² / 4; the relMSE two unbiased images of
this scene would show is floor_L + floor_C (each divided by C² + 0.01 and averaged), so
relMSE / (floor_L + floor_C) ≈ 1 means agreement within the noise. The bands (< 0.05,
0.05–0.3, > 0.3) are cut on the luminance of (L2 + C1) / 2 and the ratio is measured on L1
against C2, so a pixel's noise cannot select it into a band (as compare_bands.py); the ± is the
standard error of the band's ratio from the spread of its per-pixel differences. If L1 has
lodestar's `variance` channels (Var[pixel mean]), the floor they give is printed as a check.
"""
import sys
import numpy as np
import OpenEXR


def load(path):
    ch = OpenEXR.File(path).parts[0].channels
    if "RGBA" in ch:
        a = ch["RGBA"].pixels[..., :3]
    elif "RGB" in ch:
        a = ch["RGB"].pixels
    else:
        a = np.stack([ch[c].pixels for c in ("R", "G", "B")], -1)
    return np.asarray(a, dtype=np.float64)


def lum(a):
    return a @ np.array([0.2126, 0.7152, 0.0722])


def ratio_se(yl, yc):
    """Ratio of means and its standard error from the spread of per-pixel differences."""
    l, c = yl.mean(), yc.mean()
    return l / c, (yl - (l / c) * yc).std(ddof=1) / np.sqrt(yl.size) / c


def main():
    if len(sys.argv) == 3:
        L, C = load(sys.argv[1]), load(sys.argv[2])
        r, se = ratio_se(lum(L).ravel(), lum(C).ravel())
        print("mean luminance lodestar %.5f cycles %.5f ratio %.4f +- %.4f; per channel R G B %s" %
              (lum(L).mean(), lum(C).mean(), r, se, np.round(L.mean((0, 1)) / C.mean((0, 1)), 4)))
        return
    l1, n1, l2, n2, c1, c2 = sys.argv[1:7]
    n1, n2 = float(n1), float(n2)
    L1, L2, C1, C2 = load(l1), load(l2), load(c1), load(c2)
    C = 0.5 * (C1 + C2)
    den = C ** 2 + 0.01
    err = (L1 - C) ** 2 / den
    fl = (L1 - L2) ** 2 * n2 / (n1 + n2) / den
    fc = (C1 - C2) ** 2 / 4 / den
    print("mean luminance lodestar %.5f cycles %.5f ratio %.4f; per channel R G B %s" %
          (lum(L1).mean(), lum(C).mean(), lum(L1).mean() / lum(C).mean(),
           np.round(L1.mean((0, 1)) / C.mean((0, 1)), 4)))
    print("cycles seed 1 / seed 2 mean luminance %.4f (its own spread)" % (lum(C1).mean() / lum(C2).mean()))
    print("lodestar L2 / L1 mean luminance %.4f" % (lum(L2).mean() / lum(L1).mean()))
    v1 = OpenEXR.File(l1).parts[0].channels.get("variance")
    if v1 is not None:  # lodestar's own Var[pixel mean] from the samples' spread
        print("lodestar floor from L1's variance channel %.3e (from the seed pair below)" %
              (np.asarray(v1.pixels, np.float64) / den).mean())
    print("relMSE(L1, C) %.3e; floors: lodestar %.3e, cycles %.3e, sum %.3e; relMSE / floor sum %.2f" %
          (err.mean(), fl.mean(), fc.mean(), fl.mean() + fc.mean(), err.mean() / (fl.mean() + fc.mean())))
    key = 0.5 * (lum(L2) + lum(C1))
    yl, yc = lum(L1), lum(C2)
    for lo, hi in [(0.0, 0.05), (0.05, 0.3), (0.3, np.inf)]:
        m = (key >= lo) & (key < hi)
        if m.sum() < 4:
            continue
        l, c = yl[m].mean(), yc[m].mean()
        se = ratio_se(yl[m], yc[m])[1]
        e, f = err[m].mean(), fl[m].mean() + fc[m].mean()
        print("band %.2f-%-4s (%5d px): lodestar %.5f cycles %.5f ratio %.4f +- %.4f; relMSE %.3e floor %.3e (L %.3e, C %.3e) ratio %.2f" %
              (lo, "%.2f" % hi if np.isfinite(hi) else "inf", m.sum(), l, c, l / c, se, e, f,
               fl[m].mean(), fc[m].mean(), e / f))


if __name__ == "__main__":
    main()
