"""Averages EXR images of equal sample counts (e.g. Cycles seeds) into one RGB float32 EXR
(ZIP-compressed), the form scenes/glossy_room_cycles.exr is kept in.
usage: python3 average_exr.py OUT.exr IN1.exr IN2.exr [...]"""
import sys
import numpy as np
import OpenEXR
from compare_ref import load

out, ins = sys.argv[1], sys.argv[2:]
mean = np.mean([load(p) for p in ins], axis=0).astype(np.float32)
header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
OpenEXR.File(header, {"RGB": mean}).write(out)
print("wrote", out, "mean of", len(ins), "images, mean RGB", mean.mean((0, 1)))
